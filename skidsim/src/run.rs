//! `skidsim run`: load the scenario, drive its samples into the recorder, report.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use skidsim_model::runner::InProcessRun;
use skidsim_model::scenario::Scenario;

use crate::cli::{RunArgs, RunMode};
use crate::record::{Recorder, RunEnd};
use crate::summary::Summary;

/// Steps between progress-bar updates: often enough to look live, rare enough to cost nothing.
const PROGRESS_EVERY: u64 = 1000;

pub fn run(args: &RunArgs) -> ExitCode {
    let started = Instant::now();
    let scenario = match Scenario::load(&args.scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| default_out_dir(&scenario.name));
    let summary = match args.mode() {
        RunMode::InProcess => record_in_process(&scenario, &dir, args, started),
        RunMode::Distributed => {
            eprintln!(
                "error: the distributed run is not available yet; run it in this process with \
                 `skidsim run --in-process {}`",
                args.scenario.display()
            );
            return ExitCode::from(2);
        }
    };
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
            ExitCode::from(1)
        }
    }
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

/// Steps the in-process cores into the recorder; a divergence ends the run but keeps its record.
fn record_in_process(
    scenario: &Scenario,
    dir: &Path,
    args: &RunArgs,
    started: Instant,
) -> anyhow::Result<Summary> {
    let mut recorder = Recorder::create(scenario, dir, args.every)?;
    let bar = progress_bar(scenario.steps, args.quiet);
    let mut run = InProcessRun::new(scenario);
    let mut error = None;
    let mut simulating = Duration::ZERO;
    let loop_start = Instant::now();
    loop {
        let step_start = Instant::now();
        let Some(sample) = run.step() else { break };
        simulating += step_start.elapsed();
        match sample {
            Ok(sample) => {
                recorder.record(&sample)?;
                if sample.step % PROGRESS_EVERY == 0 {
                    bar.set_position(sample.step);
                }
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
    })
}

/// A bar on stderr, or none with --quiet or when stderr is not a terminal.
fn progress_bar(steps: u64, quiet: bool) -> ProgressBar {
    if quiet || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let style = ProgressStyle::with_template(
        "{bar:40.cyan/blue} {human_pos}/{human_len} steps  {elapsed} elapsed, eta {eta}",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar());
    ProgressBar::new(steps).with_style(style)
}
