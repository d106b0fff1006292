//! Faults inflicted on a run's processes on purpose, for fault experiments and their tests:
//! `--kill plant-service@30.5` sends SIGKILL to the plant service once the recorder has reached
//! t = 30.5 s, `--hang controller-service@12` sends SIGSTOP (a hung process). The run is expected
//! to recover from its last checkpoint and end with the digest of an unfaulted run.

use std::fmt;
use std::str::FromStr;

use crate::service_binaries::SERVICES;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProcessFaultKind {
    Kill,
    Hang,
}

/// A fault on one service at a simulated time.
#[derive(Clone, Debug, PartialEq)]
pub struct ProcessFault {
    pub kind: ProcessFaultKind,
    pub service: &'static str,
    /// Seconds of simulated time.
    pub at: f64,
}

impl ProcessFault {
    /// Parses `SERVICE@SECONDS` for `kind`.
    pub fn parse(kind: ProcessFaultKind, text: &str) -> Result<ProcessFault, String> {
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
        Ok(ProcessFault { kind, service, at })
    }
}

impl fmt::Display for ProcessFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let signal = match self.kind {
            ProcessFaultKind::Kill => "SIGKILL",
            ProcessFaultKind::Hang => "SIGSTOP",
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
            ProcessFault::parse(ProcessFaultKind::Kill, "plant-service@30.5"),
            Ok(ProcessFault {
                kind: ProcessFaultKind::Kill,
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
            let why = ProcessFault::parse(ProcessFaultKind::Hang, bad).unwrap_err();
            assert!(why.contains(says), "{bad}: {why}");
        }
    }
}
