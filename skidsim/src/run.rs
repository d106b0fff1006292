//! `skidsim run`: load the scenario, drive its samples into the recorder, report.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use skidsim_model::events::ScheduledEvent;
use skidsim_model::runner::InProcessRun;
use skidsim_model::scenario::Scenario;

use crate::cli::{RecordArgs, RunArgs, RunMode};
use crate::components::Components;
use crate::launch::Launch;
use crate::record::{RunEnd, RunOutput};
use crate::recorder_state::{is_kept_step, keep_in, steps_to_keep};
use crate::run_credentials::RunCredentials;
use crate::run_status;
use crate::service_binaries::default_bin_dir;
use crate::summary::{NetworkReport, Summary};
use crate::supervisor::{new_run_id, record_run, run_network, NetworkOutcome, Recorded, Source};
use skidsim_protocol::saved::{InProcessCheckpoint, KeptCheckpoints};

/// Steps between progress-bar updates: often enough to look live, rare enough to cost nothing.
const PROGRESS_EVERY: u64 = 1000;

pub fn run(args: &RunArgs) -> ExitCode {
    let started = Instant::now();
    let scenario = match skidsim_scenario::load(&args.scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let c = &args.components;
    let components = match Components::of_run(
        [
            c.controller.as_ref(),
            c.plant.as_ref(),
            c.trajectory.as_ref(),
        ],
        &args.scenario,
        c.python.as_deref(),
    ) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e:#}");
            return ExitCode::from(2);
        }
    };
    if let Some(c) = components.iter().next() {
        let checked = match args.in_process {
            true => Err(anyhow::anyhow!(
                "the {} component {} runs in a distributed run only, not --in-process",
                c.role,
                c.spec
            )),
            false => components.check(&args.scenario),
        };
        if let Err(e) = checked {
            eprintln!("error: {e:#}");
            return ExitCode::from(2);
        }
    }
    let events = match args.events.as_deref().map(read_event_log).transpose() {
        Ok(events) => events,
        Err(e) => {
            eprintln!("error: {e:#}");
            return ExitCode::from(2);
        }
    };
    let lowlatency = match args.placement.lowlatency(args.security.secured()) {
        Ok(lowlatency) => lowlatency,
        Err(e) => {
            eprintln!("error: {e:#}");
            return ExitCode::from(2);
        }
    };
    let keep_steps = match args
        .keep_checkpoints
        .as_deref()
        .map(|times| steps_to_keep(&scenario, times))
        .transpose()
    {
        Ok(steps) => steps,
        Err(e) => {
            eprintln!("error: {e:#}");
            return ExitCode::from(2);
        }
    };
    let dir = args
        .output
        .out
        .clone()
        .unwrap_or_else(|| default_out_dir(&scenario.name));
    let keep = match save_scenario(&args.scenario, &dir)
        .and_then(|()| components.save(&dir))
        .and_then(|()| run_status::start(&dir))
        .and_then(|()| keep_steps.map(|steps| keep_in(&dir, steps)).transpose())
    {
        Ok(keep) => keep,
        Err(e) => {
            eprintln!("error: {e:#}");
            return ExitCode::from(1);
        }
    };
    let summary = match args.mode() {
        RunMode::InProcess => record_in_process(args, &scenario, events, &dir, keep, started),
        RunMode::Distributed if args.no_record => {
            return supervise(args, &scenario, &dir, lowlatency, components)
        }
        RunMode::Distributed => {
            record_distributed(args, &scenario, &dir, lowlatency, components, keep, started)
        }
    };
    report(summary, &dir)
}

/// The scenario a run ran, as given, in its output directory.
pub(crate) const SCENARIO_FILE: &str = "scenario.toml";

/// Writes the scenario file as given into the output directory as `scenario.toml`, so that
/// `skidsim diff` can tell runs of one scenario (faults aside) from runs of different ones, and
/// a fork (`skidsim resume --at`) finds the time of its base's checkpoints.
/// Read whole before writing: the file given may be that very `scenario.toml`.
fn save_scenario(scenario: &Path, dir: &Path) -> anyhow::Result<()> {
    let text =
        std::fs::read(scenario).with_context(|| format!("cannot read {}", scenario.display()))?;
    write_scenario(&text, dir)
}

/// Writes a scenario's text as the output directory's `scenario.toml` (a recorder gets the text
/// from the time-master).
fn write_scenario(text: &[u8], dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create the output directory {}", dir.display()))?;
    let path = dir.join(SCENARIO_FILE);
    skidsim_protocol::durable::write_atomically(&path, text)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// `skidsim record`: joins a run started elsewhere as its recorder.
pub fn record(args: &RecordArgs) -> ExitCode {
    let started = Instant::now();
    let interrupted = interrupt_flag();
    let source = Source {
        network: args.service.network(),
        faults: vec![],
        from_step: 0,
        run_id: args.service.run_id.clone(),
        join_timeout: args.service.join_timeout(),
        cpu: None,
        interrupted: &interrupted,
        children: None,
        log_dir: None,
    };
    let mut sink: Option<(RunOutput, ProgressBar, PathBuf)> = None;
    let outcome = record_run(source, |event| match event {
        Recorded::Started(scenario, text) => {
            let dir = args
                .output
                .out
                .clone()
                .unwrap_or_else(|| default_out_dir(&scenario.name));
            write_scenario(text.as_bytes(), &dir)?;
            let bar = progress_bar(scenario.steps, args.output.quiet);
            sink = Some((
                RunOutput::create(scenario, &dir, args.output.every, &args.output.recording)?,
                bar,
                dir,
            ));
            Ok(())
        }
        Recorded::Sample(sample) => {
            let (recorder, bar, _) = sink
                .as_mut()
                .expect("the scenario comes before the samples");
            tick(bar, sample.step);
            Ok(recorder.record(sample)?)
        }
        Recorded::Flush => match sink.as_mut() {
            Some((recorder, _, _)) => Ok(recorder.flush()?),
            None => Ok(()),
        },
    });
    let Some((recorder, bar, dir)) = sink else {
        let why = match outcome {
            Ok(o) => o
                .error
                .unwrap_or_else(|| "the run ended before it started".into()),
            Err(e) => format!("{e:#}"),
        };
        eprintln!("error: nothing recorded: {why}");
        return ExitCode::from(1);
    };
    bar.finish_and_clear();
    report(
        outcome.and_then(|o| finish_network(recorder, o, started)),
        args.host_out.as_deref().unwrap_or(&dir),
    )
}

/// Prints the summary and turns the run's end into the exit code.
pub(crate) fn report(summary: anyhow::Result<Summary>, dir: &Path) -> ExitCode {
    let error = match &summary {
        Ok(summary) => summary.error.clone(),
        Err(e) => Some(format!("{e:#}")),
    };
    run_status::end(dir, error.as_deref());
    match summary {
        Ok(summary) => {
            // The files are the result; a closed stdout (`| head`) must not fail the run.
            let mut stdout = std::io::stdout().lock();
            let _ = write!(stdout, "{summary}")
                .and_then(|()| writeln!(stdout, "output in {}", dir.display()));
            match &summary.error {
                None => ExitCode::SUCCESS,
                Some(e) => {
                    eprintln!("error: {e}");
                    ExitCode::from(1)
                }
            }
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(if e.is::<BadFile>() { 2 } else { 1 })
        }
    }
}

/// A file given to a command that it refuses as it is (a checkpoint that is damaged, truncated
/// or of another run): a bad input (exit 2), not a failed run.
#[derive(Debug)]
pub(crate) struct BadFile(pub String);

impl std::fmt::Display for BadFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadFile {}

/// An event log as the time-master writes it (events.json).
pub fn read_event_log(path: &Path) -> anyhow::Result<Vec<ScheduledEvent>> {
    skidsim_protocol::saved::read_event_log(path).map_err(|e| anyhow::anyhow!(e))
}

/// Set by Ctrl-C (once installed; later calls share the first flag).
pub(crate) fn interrupt_flag() -> Arc<AtomicBool> {
    static FLAG: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        let f = flag.clone();
        if let Err(e) = ctrlc::set_handler(move || f.store(true, Ordering::Relaxed)) {
            eprintln!("warning: Ctrl-C will not stop the run cleanly: {e}");
        }
        flag
    })
    .clone()
}

pub(crate) fn tick(bar: &ProgressBar, step: u64) {
    if step.is_multiple_of(PROGRESS_EVERY) {
        bar.set_position(step);
    }
}

/// Starts the services on this machine and records the run they compute.
fn record_distributed(
    args: &RunArgs,
    scenario: &Scenario,
    dir: &Path,
    lowlatency: bool,
    components: Components,
    keep: Option<KeptCheckpoints>,
    started: Instant,
) -> anyhow::Result<Summary> {
    let credentials = args.security.credentials()?;
    let mut recorder = RunOutput::create(scenario, dir, args.output.every, &args.output.recording)?;
    if let Some(keep) = &keep {
        recorder.keep_states(keep);
    }
    let bar = progress_bar(scenario.steps, args.output.quiet);
    let mut launch = local_launch(
        args,
        dir,
        lowlatency,
        credentials.as_ref(),
        components,
        keep,
    );
    let run_id = launch.run_id.get_or_insert_with(|| new_run_id(scenario));
    recorder.write_unfinished_summary(run_id, credentials.is_some())?;
    let interrupted = interrupt_flag();
    let outcome = run_network(
        &args.scenario,
        scenario,
        0,
        &launch,
        &interrupted,
        into_recorder(&mut recorder, &bar),
    )?;
    bar.finish_and_clear();
    finish_network(recorder, resume_hint(outcome, dir), started)
}

/// Starts the services on this machine and supervises them without recording (`--no-record`):
/// the run ends as its time-master says.
fn supervise(
    args: &RunArgs,
    scenario: &Scenario,
    dir: &Path,
    lowlatency: bool,
    components: Components,
) -> ExitCode {
    let outcome = args.security.credentials().and_then(|credentials| {
        let launch = local_launch(
            args,
            dir,
            lowlatency,
            credentials.as_ref(),
            components,
            None,
        );
        run_network(
            &args.scenario,
            scenario,
            0,
            &launch,
            &interrupt_flag(),
            |_| Ok(()),
        )
    });
    let error = match &outcome {
        Ok(outcome) => outcome.error.clone(),
        Err(e) => Some(format!("{e:#}")),
    };
    run_status::end(dir, error.as_deref());
    match outcome {
        Ok(NetworkOutcome {
            error: None,
            run_id,
            restarts,
            ..
        }) => {
            println!(
                "run {run_id} completed ({restarts} restart(s); not recorded); output in {}",
                dir.display()
            );
            ExitCode::SUCCESS
        }
        Ok(NetworkOutcome { error: Some(e), .. }) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}

/// The launch of a local distributed run, its files in `dir`.
fn local_launch(
    args: &RunArgs,
    dir: &Path,
    lowlatency: bool,
    credentials: Option<&RunCredentials>,
    components: Components,
    keep_checkpoints: Option<KeptCheckpoints>,
) -> Launch {
    Launch {
        bin_dir: default_bin_dir(),
        log_dir: dir.join("logs"),
        events: args.events.clone(),
        event_log: Some(dir.join("events.json")),
        lowlatency,
        cpu: args.placement.cpu(),
        aux_cpu: args.placement.aux_cpu(),
        run_id: args.run_id.clone(),
        port: args.port,
        credentials: credentials.map(|c| c.root().to_path_buf()),
        checkpoint_file: Some(dir.join("checkpoint.bin")),
        resume: false,
        keep_checkpoints,
        real_time: args.real_time,
        restarts: args.recovery.restarts,
        faults: args.recovery.faults(),
        master: (&args.master).into(),
        record: !args.no_record,
        components,
        status_in: Some(dir.to_path_buf()),
    }
}

/// What a local distributed run hands over, into the recorder, with the progress bar.
pub(crate) fn into_recorder<'a>(
    recorder: &'a mut RunOutput,
    bar: &'a ProgressBar,
) -> impl FnMut(Recorded<'_>) -> anyhow::Result<()> + 'a {
    |event| match event {
        Recorded::Started(..) => Ok(()),
        Recorded::Sample(sample) => {
            tick(bar, sample.step);
            Ok(recorder.record(sample)?)
        }
        Recorded::Flush => Ok(recorder.flush()?),
    }
}

/// A run that stopped after its time-master saved a checkpoint can be resumed: its error says
/// how.
pub(crate) fn resume_hint(mut outcome: NetworkOutcome, dir: &Path) -> NetworkOutcome {
    if let Some(error) = outcome.error.as_mut() {
        if dir.join("checkpoint.bin").exists() {
            error.push_str(&format!(
                "; every sample so far is in {0}, and `skidsim resume {0}` continues the run from its last checkpoint",
                dir.display()
            ));
        }
    }
    outcome
}

pub(crate) fn finish_network(
    recorder: RunOutput,
    outcome: NetworkOutcome,
    started: Instant,
) -> anyhow::Result<Summary> {
    let rejected = outcome
        .reports
        .iter()
        .map(|r| (r.name.clone(), r.progress.rejected))
        .collect();
    recorder.finish(RunEnd {
        error: outcome.error,
        simulation_seconds: outcome.loop_seconds,
        loop_seconds: outcome.loop_seconds,
        started,
        network: Some(NetworkReport {
            run_id: outcome.run_id,
            rejected,
            restarts: outcome.restarts,
            late_exits: outcome.late_exits,
            secured: outcome.secured,
            stalls: outcome.stalls,
        }),
    })
}

/// out/<scenario name>, with anything but letters, digits, '-' and '_' replaced, so a name
/// cannot point elsewhere.
fn default_out_dir(name: &str) -> PathBuf {
    let safe: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    Path::new("out").join(safe)
}

/// Runs the scenario's cores in this process into a new recorder.
fn record_in_process(
    args: &RunArgs,
    scenario: &Scenario,
    events: Option<Vec<ScheduledEvent>>,
    dir: &Path,
    keep: Option<KeptCheckpoints>,
    started: Instant,
) -> anyhow::Result<Summary> {
    let recorder = RunOutput::create(scenario, dir, args.output.every, &args.output.recording)?;
    let run = match events {
        Some(events) => InProcessRun::with_events(scenario, events),
        None => InProcessRun::new(scenario),
    };
    let keep = match keep {
        Some(kept) => Some(InProcessKeep {
            kept,
            scenario_toml: std::fs::read_to_string(dir.join(SCENARIO_FILE))
                .with_context(|| format!("cannot read {}", dir.join(SCENARIO_FILE).display()))?,
        }),
        None => None,
    };
    record_in_process_run(run, recorder, keep, args.output.quiet, started)
}

/// Where an in-process run keeps checkpoints and which, and the scenario they are of.
pub(crate) struct InProcessKeep {
    pub kept: KeptCheckpoints,
    pub scenario_toml: String,
}

/// Steps in-process cores (from wherever `run` stands) into the recorder; a divergence ends the
/// run but keeps its record. With `keep`, the run's state before each kept checkpoint step (of
/// the scenario's `checkpoint_every`, as a distributed run's) is written there.
pub(crate) fn record_in_process_run(
    mut run: InProcessRun,
    mut recorder: RunOutput,
    keep: Option<InProcessKeep>,
    quiet: bool,
    started: Instant,
) -> anyhow::Result<Summary> {
    if let Some(keep) = &keep {
        recorder.keep_states(&keep.kept);
    }
    let bar = progress_bar(run.scenario().steps, quiet);
    let mut error = None;
    let mut simulating = Duration::ZERO;
    let loop_start = Instant::now();
    loop {
        let k = run.next_step();
        if let Some(keep) = keep
            .as_ref()
            .filter(|keep| is_kept_step(run.scenario(), &keep.kept, k))
        {
            InProcessCheckpoint {
                scenario_toml: keep.scenario_toml.clone(),
                events: run.events().to_vec(),
                snapshot: run.snapshot(),
            }
            .write_kept(&keep.kept.dir)
            .map_err(|e| anyhow::anyhow!(e))?;
        }
        let step_start = Instant::now();
        let Some(sample) = run.step() else { break };
        simulating += step_start.elapsed();
        match sample {
            Ok(sample) => {
                recorder.record(&sample)?;
                tick(&bar, sample.step);
            }
            Err(e) => {
                error = Some(e.to_string());
                break;
            }
        }
    }
    let loop_seconds = loop_start.elapsed().as_secs_f64();
    bar.finish_and_clear();
    recorder.finish(RunEnd {
        error,
        simulation_seconds: simulating.as_secs_f64(),
        loop_seconds,
        started,
        network: None,
    })
}

/// A bar on stderr, or none with --quiet or when stderr is not a terminal.
pub(crate) fn progress_bar(steps: u64, quiet: bool) -> ProgressBar {
    if quiet || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let style = ProgressStyle::with_template(
        "{bar:40.cyan/blue} {human_pos}/{human_len} steps  {elapsed} elapsed, eta {eta}",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar());
    ProgressBar::new(steps).with_style(style)
}
