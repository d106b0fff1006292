//! Faults inflicted on a run's processes on purpose, for fault experiments and their tests:
//! `--kill plant-service@30.5` sends SIGKILL to the plant service once the recorder has reached
//! t = 30.5 s, `--hang controller-service@12` sends SIGSTOP (a hung process). The run is expected
//! to recover from its last checkpoint and end with the digest of an unfaulted run.

use std::fmt;
use std::str::FromStr;

use crate::network::SERVICES;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaultKind {
    Kill,
    Hang,
}

/// A fault on one service at a simulated time.
#[derive(Clone, Debug, PartialEq)]
pub struct Fault {
    pub kind: FaultKind,
    pub service: &'static str,
    /// Seconds of simulated time.
    pub at: f64,
}

impl Fault {
    /// Parses `SERVICE@SECONDS` for `kind`.
    pub fn parse(kind: FaultKind, text: &str) -> Result<Fault, String> {
        let (service, at) = text
            .split_once('@')
            .ok_or_else(|| format!("`{text}` is not SERVICE@SECONDS (e.g. plant-service@30)"))?;
        let service = SERVICES
            .iter()
            .copied()
            .find(|s| *s == service)
            .ok_or_else(|| format!("`{service}` is not a service ({})", SERVICES.join(", ")))?;
        let at = f64::from_str(at)
            .ok()
            .filter(|t| t.is_finite() && *t >= 0.0)
            .ok_or_else(|| format!("`{at}` is not a time in seconds (a number ≥ 0)"))?;
        Ok(Fault { kind, service, at })
    }
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let signal = match self.kind {
            FaultKind::Kill => "SIGKILL",
            FaultKind::Hang => "SIGSTOP",
        };
        write!(f, "{signal} to {} at t = {} s", self.service, self.at)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_service_and_time_and_names_what_is_wrong() {
        assert_eq!(
            Fault::parse(FaultKind::Kill, "plant-service@30.5"),
            Ok(Fault {
                kind: FaultKind::Kill,
                service: "plant-service",
                at: 30.5
            })
        );
        for (bad, says) in [
            ("plant-service", "SERVICE@SECONDS"),
            ("plant@3", "not a service"),
            ("time-master@-1", "not a time"),
            ("time-master@nan", "not a time"),
        ] {
            let why = Fault::parse(FaultKind::Hang, bad).unwrap_err();
            assert!(why.contains(says), "{bad}: {why}");
        }
    }
}
