//! The recorder's state at a kept checkpoint (`checkpoints/step-<K>.recorder`, beside the
//! checkpoint `step-<K>.bin`): the digest, the summary statistics and the plot buffer after the
//! steps before K, and the rows written. A fork from K resumes the recorder from it instead of
//! reading the K rows back and digesting and summarising them again ([`crate::fork`]).
//!
//! bincode behind a tag that names the format, checksummed and written atomically
//! ([`skidsim_protocol::durable`]): a damaged, truncated or foreign file is refused, never taken
//! for the state of the run.

use std::path::{Path, PathBuf};

use anyhow::Context;
use bincode::serde::Compat;
use skidsim_model::sample::RunDigest;
use skidsim_model::scenario::Scenario;
use skidsim_protocol::durable::{read_checked, write_checked, ReadError};
use skidsim_protocol::saved::KeptCheckpoints;

use crate::plots::PlotState;
use crate::summary::StatsState;

/// The folder of a run's kept checkpoints, in its output folder.
pub const CHECKPOINTS_DIR: &str = "checkpoints";

/// The first field of the file: what it is, and the version of its layout.
const TAG: &str = "skidsim recorder state 1";

/// What the recorder had accumulated before step `step`.
pub struct RecorderState {
    pub step: u64,
    pub rows: u64,
    pub digest: RunDigest,
    pub stats: StatsState,
    pub plot: PlotState,
}

type Encoded = (String, u64, u64, Compat<RunDigest>, StatsState, PlotState);

/// Whether a run keeping `kept` keeps a checkpoint of step `k`: one of the scenario's
/// (`checkpoint_every`; none at 0 or at the end) that `kept` names.
pub fn is_kept_step(scenario: &Scenario, kept: &KeptCheckpoints, k: u64) -> bool {
    is_checkpoint_step(scenario, k) && kept.keeps(k)
}

fn is_checkpoint_step(scenario: &Scenario, k: u64) -> bool {
    let every = scenario.checkpoint_every;
    every > 0 && k > 0 && k.is_multiple_of(every) && k < scenario.steps
}

/// The steps `--keep-checkpoints[=T,...]` keeps: every checkpoint (None) with no time, else
/// the steps of the times given, each of which must be one of the scenario's checkpoints.
pub fn steps_to_keep(scenario: &Scenario, times: &[f64]) -> anyhow::Result<Option<Vec<u64>>> {
    if times.is_empty() {
        return Ok(None);
    }
    let every = scenario.checkpoint_every;
    let last = scenario.steps.saturating_sub(1) / every.max(1) * every;
    if every == 0 || last == 0 {
        anyhow::bail!(
            "--keep-checkpoints={}: the scenario has no checkpoint before its end \
             (checkpoint_every = {} s)",
            join_times(times),
            scenario.time_of(every)
        );
    }
    let mut steps = Vec::with_capacity(times.len());
    for &t in times {
        let k = scenario.step_of(t);
        if !(t.is_finite() && is_checkpoint_step(scenario, k)) {
            anyhow::bail!(
                "--keep-checkpoints={t}: not a checkpoint of the scenario, which has one every \
                 {} s from {} s to {} s",
                scenario.time_of(every),
                scenario.time_of(every),
                scenario.time_of(last)
            );
        }
        steps.push(k);
    }
    steps.sort_unstable();
    steps.dedup();
    Ok(Some(steps))
}

fn join_times(times: &[f64]) -> String {
    times
        .iter()
        .map(f64::to_string)
        .collect::<Vec<_>>()
        .join(",")
}

/// The checkpoints a run keeps in `out`/checkpoints (created): those of `steps` (every one
/// when None).
pub fn keep_in(out: &Path, steps: Option<Vec<u64>>) -> anyhow::Result<KeptCheckpoints> {
    Ok(KeptCheckpoints {
        dir: checkpoints_dir(out)?,
        steps,
    })
}

/// The file of the recorder's state at `step` in a folder of kept checkpoints.
pub fn state_file(dir: &Path, step: u64) -> PathBuf {
    dir.join(format!("step-{step}.recorder"))
}

impl RecorderState {
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        let encoded = (
            TAG,
            self.step,
            self.rows,
            Compat(&self.digest),
            &self.stats,
            &self.plot,
        );
        let bytes = bincode::encode_to_vec(encoded, bincode::config::standard())
            .map_err(std::io::Error::other)?;
        write_checked(&state_file(dir, self.step), &bytes)
    }

    /// The state at `step` kept in `dir`; None if there is none (a run recorded before the
    /// recorder kept its state); an error if the file is damaged or not a state of `step`.
    pub fn read(dir: &Path, step: u64) -> Result<Option<RecorderState>, String> {
        let path = state_file(dir, step);
        let bad = |why: String| format!("recorder state {}: {why}", path.display());
        let bytes = match read_checked(&path) {
            Ok(bytes) => bytes,
            Err(ReadError::Io(e)) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(bad(e.to_string())),
        };
        let decoded: Result<(Encoded, usize), _> =
            bincode::decode_from_slice(&bytes, bincode::config::standard());
        let ((tag, saved_step, rows, Compat(digest), stats, plot), read) = match decoded {
            Ok(decoded) => decoded,
            Err(e) => return Err(bad(format!("not a recorder state of this skidsim ({e})"))),
        };
        if tag != TAG || read != bytes.len() {
            return Err(bad(format!(
                "not a recorder state of this skidsim (`{tag}`, {read} of {} bytes read)",
                bytes.len()
            )));
        }
        if saved_step != step || digest.samples() != step {
            return Err(bad(format!(
                "it is the state at step {saved_step} after {} samples, not at step {step}",
                digest.samples()
            )));
        }
        Ok(Some(RecorderState {
            step,
            rows,
            digest,
            stats,
            plot,
        }))
    }
}

/// Where a run keeps its checkpoints, created.
pub fn checkpoints_dir(out: &Path) -> anyhow::Result<PathBuf> {
    let dir = out.join(CHECKPOINTS_DIR);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    Ok(dir)
}
