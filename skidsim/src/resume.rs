//! `skidsim resume DIR`: continues a distributed run that stopped before its end (its
//! time-master died, or a lost service found no replacement) from the last checkpoint the
//! time-master saved in `DIR/checkpoint.bin`, in the same output directory, under the same run
//! id. The samples before the checkpoint are read back from `DIR/samples.parquet` or
//! `DIR/samples.csv` (both lossless: [`crate::read_back`]) into the new recorder, so the sample
//! files, the plots, the summary and the digest cover the whole run and equal those of a run
//! that never stopped.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context};
use skidsim_protocol::saved::SavedRun;

use crate::cli::ResumeArgs;
use crate::components::Components;
use crate::continued::{replay_rows, resume_launch};
use crate::formats::samples_file;
use crate::launch::Launch;
use crate::read_back::SampleRows;
use crate::record::RunOutput;
use crate::run::{
    finish_network, interrupt_flag, into_recorder, progress_bar, report, resume_hint, BadFile,
};
use crate::summary::Summary;
use crate::supervisor::run_network;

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
