//! The time-master service: reads the scenario, admits the participants, holds them at the
//! readiness barrier, grants steps conservatively, keeps the event log and the checkpoints,
//! watches liveliness and heartbeats, recovers from a lost participant, and ends the run. The
//! decisions are the lockstep's `TimeMaster`'s, served by `skidsim_lockstep::time_master`; this
//! is its command line.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use skidsim_lockstep::access::{parse_participants, Credentials, DEFAULT_PARTICIPANTS};
use skidsim_lockstep::master::MasterConfig;
use skidsim_lockstep::termination::{self, OnSignal};
use skidsim_lockstep::time_master::{serve, MasterRun, RunFiles};
use skidsim_protocol::keys::{Keys, MASTER_NAME};
use skidsim_protocol::saved::{read_event_log, KeptCheckpoints, SavedRun};
use skidsim_protocol::wire::RunConfig;
use skidsim_services::service::{init_logging, parse_real_time, ServiceArgs, EXIT_CODES};

/// skidsim time-master: sequences every step of a distributed run.
#[derive(Parser)]
#[command(version, after_help = EXIT_CODES)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
    /// The scenario file (TOML) that configures the whole run.
    #[arg(long, env = "SKIDSIM_SCENARIO", required_unless_present = "resume")]
    scenario: Option<PathBuf>,
    /// Keep the last checkpoint (and the event log) in this file, rewritten at every checkpoint
    /// and injection, so that a run whose time-master died can be resumed with --resume.
    #[arg(long, env = "SKIDSIM_CHECKPOINT_FILE")]
    checkpoint_file: Option<PathBuf>,
    /// Also keep every checkpoint of the run in this folder, one file a checkpoint
    /// (`step-<K>.bin`), for runs forked from it (`skidsim resume DIR --at T`).
    #[arg(long, value_name = "DIR")]
    keep_checkpoints: Option<PathBuf>,
    /// With --keep-checkpoints, keep the checkpoints of these steps only [default: every one].
    #[arg(
        long,
        value_name = "K,...",
        value_delimiter = ',',
        requires = "keep_checkpoints"
    )]
    keep_steps: Option<Vec<u64>>,
    /// Resume the run saved in this checkpoint file (its scenario and events; --scenario and
    /// --events are not used): everyone restores its last checkpoint after the barrier.
    #[arg(long, conflicts_with = "events")]
    resume: Option<PathBuf>,
    /// How long (ms) to wait for the replacement of a lost participant (0: a lost participant
    /// fails the run at once).
    #[arg(long, env = "SKIDSIM_RECOVERY_TIMEOUT_MS", default_value_t = 30_000, value_parser = clap::value_parser!(u64).range(0..=3_600_000))]
    recovery_timeout_ms: u64,
    /// Replay this event log (JSON, as written by --event-log) instead of the scenario's events.
    #[arg(long)]
    events: Option<PathBuf>,
    /// Write the run's event log (JSON) here at the end.
    #[arg(long, env = "SKIDSIM_EVENT_LOG")]
    event_log: Option<PathBuf>,
    /// Write what the time-master did (JSON: `restores`, `stalls`) here at the end.
    #[arg(long, value_name = "FILE")]
    report: Option<PathBuf>,
    /// How many steps grants may run ahead of the slowest participant.
    #[arg(long, default_value_t = 4096, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    window: u64,
    /// Pace the run at this multiple of real time (1: one simulated second per second), to watch
    /// it live or to let clients that act on the wall clock keep up [default: as fast as it goes].
    #[arg(long, env = "SKIDSIM_REAL_TIME", value_name = "FACTOR", value_parser = parse_real_time)]
    real_time: Option<f64>,
    /// A participant not heard from for this long (ms) has hung and fails the run.
    #[arg(long, default_value_t = 1500, value_parser = clap::value_parser!(u64).range(100..=600_000))]
    heartbeat_timeout_ms: u64,
    /// A run in which no participant's step advances for this long (ms), every participant
    /// alive, has stalled (a sample lost in flight): it goes back to its last checkpoint, and
    /// fails if it stalls again at the same step (0: never).
    #[arg(long, default_value_t = 3000, value_parser = clap::value_parser!(u64).range(0..=3_600_000))]
    stall_timeout_ms: u64,
    /// A federate (named in --participants) whose force samples the plant applies as ε at
    /// every step.
    #[arg(long, env = "SKIDSIM_FORCE_FEDERATE", value_name = "NAME")]
    force_federate: Option<String>,
    /// The participants of the run, as NAME=ROLE (roles: plant, controller, trajectory, recorder, federate).
    #[arg(
        long,
        env = "SKIDSIM_PARTICIPANTS",
        value_delimiter = ',',
        default_value = DEFAULT_PARTICIPANTS
    )]
    participants: Vec<String>,
}

/// Everything the run's configuration needs (and the saved run to resume), or the message that
/// says what is wrong.
fn configure(cli: &Cli) -> Result<MasterRun, String> {
    let keys = Keys::new(&cli.service.run_id).map_err(|e| e.to_string())?;
    let saved = cli
        .resume
        .as_ref()
        .map(|path| SavedRun::read(path, keys.run()))
        .transpose()?;
    let scenario_toml = match (&saved, &cli.scenario) {
        (Some(saved), _) => saved.run.scenario_toml.clone(),
        (None, Some(path)) => {
            std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?
        }
        (None, None) => return Err("--scenario or --resume is needed".into()),
    };
    let scenario = skidsim_scenario::parse(&scenario_toml).map_err(|e| e.to_string())?;
    let events = match (&saved, &cli.events) {
        (Some(saved), _) => saved.events.clone(),
        (None, Some(path)) => read_event_log(path)?,
        (None, None) => scenario.events.clone(),
    };
    if let Some(dir) = &cli.keep_checkpoints {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("--keep-checkpoints {}: {e}", dir.display()))?;
    }
    let expected = parse_participants(&cli.participants).map_err(|e| format!("--{e}"))?;
    if let Some(dir) = &cli.service.credentials {
        let credentials = Credentials::open(dir).map_err(|e| e.to_string())?;
        credentials.check_name(MASTER_NAME)?;
        credentials.check_participants(&expected)?;
    }
    let run = RunConfig {
        scenario_toml,
        events,
        steps: scenario.steps,
        window: cli.window,
        force_from: cli.force_federate.clone(),
        checkpoint_every: scenario.checkpoint_every,
    };
    let config = MasterConfig {
        run,
        expected,
        heartbeat_timeout_ms: cli.heartbeat_timeout_ms,
        stall_timeout_ms: cli.stall_timeout_ms,
        recovery_timeout_ms: cli.recovery_timeout_ms,
        steps_per_ms: cli.real_time.map(|factor| factor / (scenario.dt * 1000.0)),
    };
    Ok(MasterRun {
        network: cli.service.network(),
        keys,
        config,
        dt: scenario.dt,
        saved,
        join_timeout: Duration::from_secs_f64(cli.service.join_timeout),
        files: RunFiles {
            checkpoint_file: cli.checkpoint_file.clone(),
            keep_checkpoints: cli.keep_checkpoints.clone().map(|dir| KeptCheckpoints {
                dir,
                steps: cli.keep_steps.clone(),
            }),
            event_log: cli.event_log.clone(),
            report: cli.report.clone(),
        },
    })
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging();
    termination::install(OnSignal::Flag);
    let run = match configure(&cli) {
        Ok(c) => c,
        Err(e) => {
            tracing::error!("time-master: {e}");
            return ExitCode::from(2);
        }
    };
    match serve(run) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            tracing::error!("time-master: {e}");
            ExitCode::from(2)
        }
    }
}
