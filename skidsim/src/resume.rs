//! `skidsim resume DIR`: continues a distributed run that stopped before its end (its
//! time-master died, or a lost service found no replacement) from the last checkpoint the
//! time-master saved in `DIR/checkpoint.bin`, in the same output directory, under the same run
//! id. The samples before the checkpoint are read back from `DIR/samples.parquet` or
//! `DIR/samples.csv` (both lossless: [`crate::read_back`]) into the new recorder, so the sample
//! files, the plots, the summary and the digest cover the whole run and equal those of a run
//! that never stopped.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context};
use skidsim_model::core::Core;
use skidsim_model::sample::Sample;
use skidsim_model::scenario::Scenario;
use skidsim_protocol::saved::SavedRun;

use crate::cli::{MasterArgs, ResumeArgs};
use crate::components::Components;
use crate::formats::samples_file;
use crate::read_back::SampleRows;
use crate::record::RunOutput;
use crate::run::{
    finish_network, interrupt_flag, into_recorder, progress_bar, report, resume_hint, BadFile,
};
use crate::summary::Summary;
use crate::supervisor::{default_bin_dir, run_network, Launch};

pub fn resume(args: &ResumeArgs) -> ExitCode {
    let started = Instant::now();
    match (args.at, &args.fork_out) {
        (Some(at), Some(out)) => report(crate::fork::fork(args, at, out, started), out),
        _ => report(resume_run(args, started), &args.out),
    }
}

fn resume_run(args: &ResumeArgs, started: Instant) -> anyhow::Result<Summary> {
    let dir = &args.out;
    let summary_path = dir.join("summary.json");
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&summary_path)
            .with_context(|| format!("cannot read {}", summary_path.display()))?,
    )
    .with_context(|| format!("{} is not a run summary", summary_path.display()))?;
    if summary["completed"] == true {
        bail!(
            "the run in {} completed: there is nothing to resume",
            dir.display()
        );
    }
    let Some(run_id) = summary["network"]["run_id"].as_str() else {
        bail!(
            "{} is not the summary of a distributed run",
            summary_path.display()
        );
    };
    if summary["every"] != 1 {
        bail!(
            "{} keeps every {}th step only: the samples before the checkpoint cannot be read back",
            dir.display(),
            summary["every"]
        );
    }
    let secured = args.security.secured();
    if summary["network"]["secured"] == true && !secured {
        bail!(
            "the run in {} was secured (mutual TLS and access control): resume it secured, with \
             --secure or --credentials DIR",
            dir.display()
        );
    }
    let lowlatency = args.placement.lowlatency(secured)?;
    let credentials = args.security.credentials()?;
    let checkpoint = dir.join("checkpoint.bin");
    if !checkpoint.exists() {
        bail!(
            "there is no {} (the run stopped before its first checkpoint?)",
            checkpoint.display()
        );
    }
    let saved = SavedRun::read(&checkpoint, run_id).map_err(BadFile)?;
    let scenario = skidsim_scenario::parse(&saved.run.scenario_toml)
        .with_context(|| format!("the scenario saved in {}", checkpoint.display()))?;
    let from = saved.checkpoint.step;

    let Some((format, samples)) = samples_file(dir) else {
        bail!(
            "{} holds neither a complete samples.parquet nor samples.csv: the samples before the \
             checkpoint cannot be read back",
            dir.display()
        );
    };
    let before = SampleRows::move_aside(&samples)?;
    let mut recorder = RunOutput::create(&scenario, dir, 1, &args.recording)?;
    replay_rows(
        SampleRows::open(format, &before)?,
        &scenario,
        from,
        &mut recorder,
    )?;

    let launch = Launch {
        // The checkpoint's snapshots are its components': the run goes on with the same ones.
        components: Components::saved(dir)?,
        ..resume_launch(
            args,
            dir,
            run_id.to_string(),
            &checkpoint,
            lowlatency,
            credentials.as_ref().map(|c| c.root()),
            None,
        )
    };
    println!(
        "resuming run {run_id} from its checkpoint of step {from} (t = {} s)",
        scenario.time_of(from)
    );
    let bar = progress_bar(scenario.steps, args.quiet);
    let outcome = run_network(
        &checkpoint,
        &scenario,
        from,
        &launch,
        &interrupt_flag(),
        into_recorder(&mut recorder, &bar),
    )?;
    bar.finish_and_clear();
    if outcome.error.is_none() {
        std::fs::remove_file(&before)
            .with_context(|| format!("cannot remove {}", before.display()))?;
    }
    finish_network(recorder, resume_hint(outcome, dir), started)
}

/// Hands the rows of steps below `until` of an earlier run's samples to the recorder, checking
/// that none is missing. Reads a row at a time: a long run's file need not fit in memory.
pub(crate) fn replay_rows(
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
pub(crate) fn resume_launch(
    args: &ResumeArgs,
    out: &Path,
    run_id: String,
    checkpoint: &Path,
    lowlatency: bool,
    credentials: Option<&Path>,
    keep_checkpoints: Option<PathBuf>,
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
        master: MasterArgs::default(),
        record: true,
        components: Components::default(),
    }
}
