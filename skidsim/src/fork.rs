//! Forks: a run continued from a kept checkpoint of another run with its own scenario and events
//! from there on (`skidsim resume BASE --at T --scenario CASE --out DIR`).
//!
//! Cases of a fault campaign are often the same run up to the time their faults begin. The
//! prefix is then computed once: the base run keeps its checkpoints (`skidsim run
//! --keep-checkpoints`), and each case starts from the base's checkpoint at T. The steps below
//! T are the base's, so the fork's sample files, summary and digest cover the whole run: its
//! recorder goes on from the base's recorder state kept with the checkpoint
//! ([`crate::recorder_state`]) with the rows of its sample files copied from the base's, or,
//! when the base kept no such state or the fork writes a file the base has not (run.mcap, the
//! live view), reads the rows back from the base's samples.parquet or samples.csv and records
//! them again. A fork's digest is that of the case run from step 0, because a checkpoint holds
//! the whole state of the run and the case is checked to be the same run as the base before T
//! ([`Scenario::same_run_before`]).
//!
//! A fork runs as its base did: in-process from an in-process base, distributed (a new run id,
//! the services started on this machine) from a distributed one.

use std::path::Path;
use std::time::Instant;

use anyhow::{anyhow, bail, Context};
use skidsim_model::events::ScheduledEvent;
use skidsim_model::runner::InProcessRun;
use skidsim_model::scenario::{same_events_before, Scenario};
use skidsim_protocol::saved::{
    kept_file, kept_steps, InProcessCheckpoint, KeptCheckpoints, SavedRun,
};

use crate::cli::ResumeArgs;
use crate::components::Components;
use crate::continued::{replay_rows, resume_launch};
use crate::launch::Launch;
use crate::read_back::SampleRows;
use crate::record::{Prefix, RunOutput};
use crate::recorder_state::{keep_in, steps_to_keep, RecorderState, CHECKPOINTS_DIR};
use crate::run::{
    finish_network, interrupt_flag, into_recorder, progress_bar, read_event_log,
    record_in_process_run, resume_hint, BadFile, InProcessKeep, SCENARIO_FILE,
};
use crate::summary::Summary;
use crate::supervisor::{new_run_id, run_network};

/// The base run's checkpoint a fork starts from.
enum BaseCheckpoint {
    InProcess(Box<InProcessCheckpoint>),
    Distributed { run_id: String, saved: SavedRun },
}

impl BaseCheckpoint {
    fn scenario_toml(&self) -> &str {
        match self {
            BaseCheckpoint::InProcess(c) => &c.scenario_toml,
            BaseCheckpoint::Distributed { saved, .. } => &saved.run.scenario_toml,
        }
    }

    fn events(&self) -> &[ScheduledEvent] {
        match self {
            BaseCheckpoint::InProcess(c) => &c.events,
            BaseCheckpoint::Distributed { saved, .. } => &saved.events,
        }
    }
}

/// `skidsim resume BASE --at T ...`.
pub fn fork(args: &ResumeArgs, at: f64, out: &Path, started: Instant) -> anyhow::Result<Summary> {
    let base = &args.out;
    if out == base.as_path() || out.join("summary.json").exists() {
        bail!(
            "{} holds a run already: a fork needs an output folder of its own",
            out.display()
        );
    }
    let summary = read_summary(base)?;
    if summary["every"] != 1 {
        bail!(
            "{} keeps every {}th step only: a fork needs every row before its checkpoint",
            base.display(),
            summary["every"]
        );
    }
    let base_scenario = skidsim_scenario::load(&base.join(SCENARIO_FILE))
        .map_err(|e| anyhow!("the scenario of the base run: {e}"))?;
    if !(at.is_finite() && at > 0.0) {
        bail!("--at {at}: a fork starts at a checkpoint after t = 0");
    }
    let k = base_scenario.step_of(at);
    let kept = base.join(CHECKPOINTS_DIR);
    let file = kept_file(&kept, k);
    if !file.exists() {
        let steps: Vec<String> = kept_steps(&kept).iter().map(u64::to_string).collect();
        bail!(
            "no checkpoint of step {k} (t = {at} s) in {}; kept: {}. Checkpoints are kept by \
             `skidsim run --keep-checkpoints`, every `checkpoint_every` = {} s",
            kept.display(),
            if steps.is_empty() {
                "none".to_string()
            } else {
                format!("steps {}", steps.join(", "))
            },
            base_scenario.time_of(base_scenario.checkpoint_every)
        );
    }
    let checkpoint = match summary["network"]["run_id"].as_str() {
        None if args.run_id.is_some() => bail!(
            "--run-id: {} is an in-process run, so its fork is one too and has no run id",
            base.display()
        ),
        None => {
            BaseCheckpoint::InProcess(Box::new(InProcessCheckpoint::read(&file).map_err(BadFile)?))
        }
        Some(run_id) => BaseCheckpoint::Distributed {
            run_id: run_id.to_string(),
            saved: SavedRun::read(&file, run_id).map_err(BadFile)?,
        },
    };
    let base_scenario = skidsim_scenario::parse(checkpoint.scenario_toml())
        .with_context(|| format!("the scenario saved in {}", file.display()))?;

    let case_toml = match &args.scenario {
        Some(path) => std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?,
        None => checkpoint.scenario_toml().to_string(),
    };
    let case = skidsim_scenario::parse(&case_toml).map_err(|e| match &args.scenario {
        Some(path) => anyhow!("{}: {e}", path.display()),
        None => anyhow!("{e}"),
    })?;
    let events = match &args.events {
        Some(log) => read_event_log(log)?,
        None => case.events.clone(),
    };
    let not_a_fork = |why: String| {
        anyhow!(
            "the fork is not the run of {} before t = {at} s, so it cannot start from its \
             checkpoint: {why}",
            base.display()
        )
    };
    base_scenario
        .same_run_before(&case, k)
        .map_err(not_a_fork)?;
    same_events_before(checkpoint.events(), &events, k).map_err(not_a_fork)?;
    let keep_steps = args
        .keep_checkpoints
        .as_deref()
        .map(|times| steps_to_keep(&case, times))
        .transpose()?;

    let recorder = prefix_recorder(args, &case, out, k)?;
    skidsim_protocol::durable::write_atomically(&out.join(SCENARIO_FILE), case_toml.as_bytes())
        .with_context(|| format!("cannot write {}", out.join(SCENARIO_FILE).display()))?;
    println!(
        "forking {} at its checkpoint of step {k} (t = {at} s) into {}",
        base.display(),
        out.display()
    );
    let keep = keep_steps.map(|steps| keep_in(out, steps)).transpose()?;
    match checkpoint {
        BaseCheckpoint::InProcess(c) => {
            let mut run = InProcessRun::with_events(&case, events);
            run.restore(&c.snapshot);
            let keep = keep.map(|kept| InProcessKeep {
                kept,
                scenario_toml: case_toml,
            });
            record_in_process_run(run, recorder, keep, args.quiet, started)
        }
        BaseCheckpoint::Distributed { run_id, saved } => fork_distributed(
            args, &case, case_toml, events, saved, &run_id, keep, recorder, out, started,
        ),
    }
}

/// Writes the fork's saved run (the base's checkpoint with the case's scenario and events, under
/// a run id of its own) and resumes it with services started here.
#[allow(clippy::too_many_arguments)]
fn fork_distributed(
    args: &ResumeArgs,
    case: &Scenario,
    case_toml: String,
    events: Vec<ScheduledEvent>,
    saved: SavedRun,
    base_run: &str,
    keep: Option<KeptCheckpoints>,
    mut recorder: RunOutput,
    out: &Path,
    started: Instant,
) -> anyhow::Result<Summary> {
    let secured = args.security.secured();
    let lowlatency = args.placement.lowlatency(secured)?;
    let credentials = args.security.credentials()?;
    let run_id = args.run_id.clone().unwrap_or_else(|| new_run_id(case));
    let from = saved.checkpoint.step;
    let forked = SavedRun {
        run: skidsim_protocol::wire::RunConfig {
            scenario_toml: case_toml,
            events: events.clone(),
            ..saved.run
        },
        events,
        checkpoint: saved.checkpoint,
    };
    let checkpoint = out.join("checkpoint.bin");
    forked.write(&checkpoint, &run_id).map_err(|e| anyhow!(e))?;
    recorder.write_unfinished_summary(&run_id, secured)?;
    if let Some(keep) = &keep {
        recorder.keep_states(keep);
    }
    println!("run {run_id}: forked from run {base_run} at step {from}");
    // The base's snapshots are its components': the fork runs the same ones.
    let components = Components::saved(&args.out)?;
    components.save(out)?;
    let launch = Launch {
        components,
        ..resume_launch(
            args,
            out,
            run_id,
            &checkpoint,
            lowlatency,
            credentials.as_ref().map(|c| c.root()),
            keep,
        )
    };
    let bar = progress_bar(case.steps, args.quiet);
    let outcome = run_network(
        &checkpoint,
        case,
        from,
        &launch,
        &interrupt_flag(),
        into_recorder(&mut recorder, &bar),
    )?;
    bar.finish_and_clear();
    finish_network(recorder, resume_hint(outcome, out), started)
}

/// The fork's recorder, holding the base's steps before `k`: resumed from the base's recorder
/// state at `k` with the prefix of its sample files copied, when the base kept that state and
/// has a file of each of the fork's formats; else with the base's rows read back, digested,
/// summarised and written again. A damaged state is refused, not read around.
fn prefix_recorder(
    args: &ResumeArgs,
    case: &Scenario,
    out: &Path,
    k: u64,
) -> anyhow::Result<RunOutput> {
    let base = &args.out;
    let state = RecorderState::read(&base.join(CHECKPOINTS_DIR), k).map_err(BadFile)?;
    let why_not = match (&state, RunOutput::cannot_continue(&args.recording, base)) {
        (None, _) => Some("the base kept no recorder state at that step".to_string()),
        (Some(_), why) => why,
    };
    match (state, why_not) {
        (Some(state), None) => {
            println!(
                "the steps before {k}: the base's recorder state, and the rows of its sample \
                 files copied"
            );
            let prefix = Prefix { base, until: k };
            RunOutput::continue_from(case, out, &args.recording, prefix, state)
        }
        (_, why) => {
            let rows = SampleRows::open_dir(base)?;
            println!(
                "the steps before {k}: read back from {} ({})",
                rows.path().display(),
                why.unwrap_or_default()
            );
            let mut recorder = RunOutput::create(case, out, 1, &args.recording)?;
            replay_rows(rows, case, k, &mut recorder)?;
            Ok(recorder)
        }
    }
}

fn read_summary(dir: &Path) -> anyhow::Result<serde_json::Value> {
    let path = dir.join("summary.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not a run summary", path.display()))
}
