//! `<out>/status.json`: where a run of `skidsim run` (or `skidsim resume`) is, for the programs
//! that start it (the Python client's `LocalRun`, the campaign), so that they read it rather than
//! the lines it prints: its phase, this process, the output folder, the run id and the endpoint
//! clients connect to once the time-master listens, the restarts of each service so far and, at
//! the end, the error. Rewritten whole (atomically) at each change: a reader never sees half of
//! it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

/// The file's name in the run's output folder.
pub const STATUS_FILE: &str = "status.json";

/// Where a run is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    /// Reading its inputs, starting its processes: no endpoint yet.
    Starting,
    /// The time-master listens at `endpoint` (a distributed run); the run goes on.
    Running,
    /// It completed.
    Finished,
    /// It stopped before its end, as `error` says.
    Failed,
}

/// The content of `status.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunStatus {
    pub phase: Phase,
    /// The process of `skidsim` that runs it.
    pub pid: u32,
    /// The output folder.
    pub out: PathBuf,
    /// The distributed run's id, once its time-master was started.
    pub run_id: Option<String>,
    /// The time-master's endpoint, where clients connect (`tls/` when the run is secured).
    pub endpoint: Option<String>,
    /// Restarts so far, by service.
    pub restarts: BTreeMap<String, u32>,
    /// Why the run failed.
    pub error: Option<String>,
}

impl RunStatus {
    fn starting(out: &Path) -> RunStatus {
        RunStatus {
            phase: Phase::Starting,
            pid: std::process::id(),
            out: out.to_path_buf(),
            run_id: None,
            endpoint: None,
            restarts: BTreeMap::new(),
            error: None,
        }
    }
}

/// The status of a run starting in `out`, replacing whatever an earlier run left there.
pub fn start(out: &Path) -> anyhow::Result<()> {
    write(out, &RunStatus::starting(out))
}

/// Changes the status of the run in `out` (one just started, if there is none).
pub fn update(out: &Path, change: impl FnOnce(&mut RunStatus)) -> anyhow::Result<()> {
    let mut status = read(out).unwrap_or_else(|| RunStatus::starting(out));
    change(&mut status);
    write(out, &status)
}

/// The run's end, from its error if any, for a run that has a status (not `skidsim record`'s,
/// nor one refused before it started). A status that cannot be written is a warning: the run's
/// result (its summary and exit code) stands.
pub fn end(out: &Path, error: Option<&str>) {
    if read(out).is_none() {
        return;
    }
    let ended = update(out, |s| {
        s.phase = match error {
            None => Phase::Finished,
            Some(_) => Phase::Failed,
        };
        s.error = error.map(str::to_string);
    });
    if let Err(e) = ended {
        eprintln!("warning: {e:#}");
    }
}

/// The status in `out`, if there is one that parses.
pub fn read(out: &Path) -> Option<RunStatus> {
    let text = std::fs::read_to_string(out.join(STATUS_FILE)).ok()?;
    serde_json::from_str(&text).ok()
}

fn write(out: &Path, status: &RunStatus) -> anyhow::Result<()> {
    let path = out.join(STATUS_FILE);
    let json = serde_json::to_string_pretty(status).expect("a status serialises");
    skidsim_protocol::durable::write_atomically(&path, format!("{json}\n").as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_status_goes_from_starting_through_running_to_its_end() {
        let dir = tempfile::tempdir().unwrap();
        start(dir.path()).unwrap();
        assert_eq!(read(dir.path()).unwrap().phase, Phase::Starting);
        update(dir.path(), |s| {
            s.phase = Phase::Running;
            s.endpoint = Some("tcp/127.0.0.1:7447".into());
            *s.restarts.entry("plant-service".into()).or_default() += 1;
        })
        .unwrap();
        end(dir.path(), Some("the plant diverged"));
        let status = read(dir.path()).unwrap();
        assert_eq!(status.phase, Phase::Failed);
        assert_eq!(status.endpoint.as_deref(), Some("tcp/127.0.0.1:7447"));
        assert_eq!(status.restarts["plant-service"], 1);
        assert_eq!(status.error.as_deref(), Some("the plant diverged"));
        assert_eq!(status.pid, std::process::id());
    }
}
