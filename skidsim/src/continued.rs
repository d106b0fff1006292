//! What a resumed run and a fork share: the launch of the services of a run that continues
//! from a saved checkpoint, and the rows recorded before that checkpoint, handed to the new
//! recorder again.

use std::path::Path;

use anyhow::bail;
use skidsim_model::core::Core;
use skidsim_model::sample::Sample;
use skidsim_model::scenario::Scenario;
use skidsim_protocol::saved::KeptCheckpoints;

use crate::cli::ResumeArgs;
use crate::components::Components;
use crate::launch::{Launch, MasterSettings};
use crate::read_back::SampleRows;
use crate::record::RunOutput;
use crate::service_binaries::default_bin_dir;

/// Hands the rows of steps below `until` of an earlier run's samples to the recorder, checking
/// that none is missing. Reads a row at a time: a long run's file need not fit in memory.
pub fn replay_rows(
    mut rows: SampleRows,
    scenario: &Scenario,
    until: u64,
    recorder: &mut RunOutput,
) -> anyhow::Result<()> {
    let mut trajectory = scenario.trajectory();
    let mut values = [0.0; Sample::COLUMNS.len()];
    for next in 0..until {
        match rows.next_row(&mut values)? {
            Some(step) if step == next => {}
            Some(step) => bail!(
                "{}: the row of step {step} where step {next} was expected",
                rows.position()
            ),
            None => bail!(
                "{} ends at step {next}, before the checkpoint of step {until}: the run cannot \
                 be resumed from it",
                rows.path().display()
            ),
        }
        let segment = trajectory.step(next, &()).segment;
        recorder.record_values(next, segment, &values)?;
    }
    Ok(())
}

/// The services of a run that continues from `checkpoint` (its own, or a fork's) in `out`, under
/// `run_id`, placed and faulted as the command line says.
pub fn resume_launch(
    args: &ResumeArgs,
    out: &Path,
    run_id: String,
    checkpoint: &Path,
    lowlatency: bool,
    credentials: Option<&Path>,
    keep_checkpoints: Option<KeptCheckpoints>,
) -> Launch {
    Launch {
        bin_dir: default_bin_dir(),
        log_dir: out.join("logs"),
        events: None,
        event_log: Some(out.join("events.json")),
        lowlatency,
        cpu: args.placement.cpu(),
        aux_cpu: args.placement.aux_cpu(),
        run_id: Some(run_id),
        port: None,
        checkpoint_file: Some(checkpoint.to_path_buf()),
        resume: true,
        keep_checkpoints,
        real_time: args.real_time,
        restarts: args.recovery.restarts,
        faults: args.recovery.faults(),
        credentials: credentials.map(Path::to_path_buf),
        master: MasterSettings::default(),
        record: true,
        components: Components::default(),
        status_in: Some(out.to_path_buf()),
    }
}
