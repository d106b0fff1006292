//! The run files, each read and written here alone: the saved run of a distributed run
//! (`checkpoint.bin`, and every kept checkpoint for forks), the checkpoint of an in-process run,
//! and the event log (`events.json`).
//!
//! The binary files use the envelope of the wire messages ([`crate::wire::encode`]): a versioned
//! header naming the run, then the bincode body, so a file of another protocol version or of
//! another run is refused with the same errors as a message. They end with a checksum and are
//! written atomically ([`crate::durable`]), as is the event log, so a damaged, truncated or
//! torn file is refused rather than taken as state.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use skidsim_model::events::{validate_events, ScheduledEvent};
use skidsim_model::runner::RunSnapshot;

use crate::durable::{read_checked, write_atomically, write_checked};
use crate::keys::MASTER_NAME;
use crate::wire::{decode, encode, Header, RunConfig, PROTOCOL_VERSION};

/// Every participant's snapshot at one step: what a restore starts from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    pub step: u64,
    pub snapshots: BTreeMap<String, Vec<u8>>,
}

/// What a time-master needs to resume a run in a new process: the run's configuration (the
/// scenario among it), its event log and its last complete checkpoint. Written to disk at every
/// checkpoint and every accepted injection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SavedRun {
    pub run: RunConfig,
    /// The event log when it was written (events injected after the checkpoint included).
    pub events: Vec<ScheduledEvent>,
    pub checkpoint: Checkpoint,
}

/// Where a run keeps checkpoints for forks, and which: every checkpoint (`steps` None), or
/// those of the given steps only, so that a base run pays for the forks it serves and no more.
#[derive(Clone, Debug, PartialEq)]
pub struct KeptCheckpoints {
    pub dir: PathBuf,
    pub steps: Option<Vec<u64>>,
}

impl KeptCheckpoints {
    /// Whether the checkpoint of `step`, once the run reaches it, is kept.
    pub fn keeps(&self, step: u64) -> bool {
        self.steps
            .as_ref()
            .is_none_or(|steps| steps.contains(&step))
    }
}

/// The file that keeps the checkpoint at `step` in a folder of kept checkpoints (`skidsim run
/// --keep-checkpoints`, `time-master --keep-checkpoints DIR`), where a fork of the run starts.
pub fn kept_file(dir: &Path, step: u64) -> PathBuf {
    dir.join(format!("step-{step}.bin"))
}

/// The steps of the checkpoints kept in `dir`, in order (none when it does not exist).
pub fn kept_steps(dir: &Path) -> Vec<u64> {
    let mut steps: Vec<u64> = std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(|e| {
                    let name = e.ok()?.file_name().into_string().ok()?;
                    name.strip_prefix("step-")?
                        .strip_suffix(".bin")?
                        .parse()
                        .ok()
                })
                .collect()
        })
        .unwrap_or_default();
    steps.sort_unstable();
    steps
}

impl SavedRun {
    /// Reads the saved run of run `run` from `path`, its events checked.
    pub fn read(path: &Path, run: &str) -> Result<SavedRun, String> {
        let bytes = read_checkpoint(path)?;
        let (_, saved): (Header, SavedRun) =
            decode(&bytes, run).map_err(|e| format!("checkpoint file {}: {e}", path.display()))?;
        validate_events(&saved.events)
            .map_err(|why| format!("checkpoint file {}: {why}", path.display()))?;
        Ok(saved)
    }

    /// Writes it for run `run` to a temporary file, then renamed over `path`, so that a crash
    /// while writing leaves the previous file whole.
    pub fn write(&self, path: &Path, run: &str) -> Result<(), String> {
        let header = Header {
            protocol: PROTOCOL_VERSION,
            run: run.into(),
            source: MASTER_NAME.into(),
            step: self.checkpoint.step,
            epoch: 0,
        };
        write_checkpoint(path, &encode(&header, self))
    }
}

/// The run id in the envelope of an in-process checkpoint, which belongs to no network.
const IN_PROCESS_RUN: &str = "in-process";

/// An in-process run's checkpoint: what the in-process runner needs to go on from a step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InProcessCheckpoint {
    pub scenario_toml: String,
    pub events: Vec<ScheduledEvent>,
    pub snapshot: RunSnapshot,
}

impl InProcessCheckpoint {
    pub fn read(path: &Path) -> Result<InProcessCheckpoint, String> {
        let bytes = read_checkpoint(path)?;
        let (_, checkpoint): (Header, InProcessCheckpoint) = decode(&bytes, IN_PROCESS_RUN)
            .map_err(|e| format!("checkpoint file {}: {e}", path.display()))?;
        validate_events(&checkpoint.events)
            .map_err(|why| format!("checkpoint file {}: {why}", path.display()))?;
        Ok(checkpoint)
    }

    /// Writes it as its step's file in the folder of kept checkpoints `dir`.
    pub fn write_kept(&self, dir: &Path) -> Result<(), String> {
        let header = Header {
            protocol: PROTOCOL_VERSION,
            run: IN_PROCESS_RUN.into(),
            source: "skidsim".into(),
            step: self.snapshot.next_step,
            epoch: 0,
        };
        write_checkpoint(
            &kept_file(dir, self.snapshot.next_step),
            &encode(&header, self),
        )
    }
}

fn write_checkpoint(path: &Path, bytes: &[u8]) -> Result<(), String> {
    write_checked(path, bytes).map_err(|e| format!("checkpoint file {}: {e}", path.display()))
}

fn read_checkpoint(path: &Path) -> Result<Vec<u8>, String> {
    read_checked(path).map_err(|e| format!("checkpoint file {}: {e}", path.display()))
}

/// Reads an event log (a JSON list of scheduled events, as a run writes it to events.json),
/// checked as a scenario's events are.
pub fn read_event_log(path: &Path) -> Result<Vec<ScheduledEvent>, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read the event log {}: {e}", path.display()))?;
    let events: Vec<ScheduledEvent> = serde_json::from_str(&text).map_err(|e| {
        format!(
            "the event log {} is not a JSON list of events: {e}",
            path.display()
        )
    })?;
    validate_events(&events).map_err(|why| format!("the event log {}: {why}", path.display()))?;
    Ok(events)
}

/// Writes an event log that [`read_event_log`] reads back (atomically: a crash leaves the
/// previous one whole).
pub fn write_event_log(path: &Path, events: &[ScheduledEvent]) -> Result<(), String> {
    let json = serde_json::to_string_pretty(events).expect("events serialise");
    write_atomically(path, json.as_bytes())
        .map_err(|e| format!("event log {}: {e}", path.display()))
}
