//! The time-master service: reads the scenario, admits the participants, holds them at the
//! readiness barrier, grants steps conservatively, keeps the event log and the checkpoints,
//! watches liveliness and heartbeats, recovers from a lost participant, and ends the run. The
//! decisions are [`TimeMaster`]'s; this is its Zenoh shell and its checkpoint file.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::mpsc::{channel, RecvTimeoutError};
use std::time::{Duration, Instant};

use clap::Parser;
use skidsim_lockstep::access::{parse_participants, Credentials, DEFAULT_PARTICIPANTS};
use skidsim_lockstep::inject::{handle_inject, Status};
use skidsim_lockstep::keys::{Keys, MASTER_NAME};
use skidsim_lockstep::liveliness::{Vanished, TOKEN_GRACE};
use skidsim_lockstep::master::{MasterConfig, Phase, SavedRun, TimeMaster};
use skidsim_lockstep::service::{init_logging, parse_real_time, ServiceArgs, EXIT_CODES};
use skidsim_lockstep::wire::{
    decode, encode, Header, JoinReply, JoinRequest, MasterMessage, Progress, RunConfig, Snapshot,
    PROTOCOL_VERSION,
};
use skidsim_model::events::ScheduledEvent;
use skidsim_model::scenario::Scenario;
use zenoh::qos::CongestionControl;
use zenoh::query::Query;
use zenoh::sample::SampleKind;
use zenoh::Wait;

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
fn configure(cli: &Cli) -> Result<(Keys, MasterConfig, f64, Option<SavedRun>), String> {
    let keys = Keys::new(&cli.service.run_id).map_err(|e| e.to_string())?;
    let saved = cli
        .resume
        .as_ref()
        .map(|path| read_saved_run(path, keys.run()))
        .transpose()?;
    let scenario_toml = match (&saved, &cli.scenario) {
        (Some(saved), _) => saved.run.scenario_toml.clone(),
        (None, Some(path)) => {
            std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?
        }
        (None, None) => return Err("--scenario or --resume is needed".into()),
    };
    let scenario = Scenario::parse(&scenario_toml).map_err(|e| e.to_string())?;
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
        recovery_timeout_ms: cli.recovery_timeout_ms,
        steps_per_ms: cli.real_time.map(|factor| factor / (scenario.dt * 1000.0)),
    };
    Ok((keys, config, scenario.dt, saved))
}

/// Reads a checkpoint file written by --checkpoint-file for the same run id.
fn read_saved_run(path: &PathBuf, run: &str) -> Result<SavedRun, String> {
    let bytes =
        std::fs::read(path).map_err(|e| format!("checkpoint file {}: {e}", path.display()))?;
    let (_, saved): (Header, SavedRun) =
        decode(&bytes, run).map_err(|e| format!("checkpoint file {}: {e}", path.display()))?;
    skidsim_model::events::validate_events(&saved.events)
        .map_err(|why| format!("checkpoint file {}: {why}", path.display()))?;
    Ok(saved)
}

/// Writes the run's state for --resume: to a temporary file, then renamed over the old one, so
/// a crash while writing leaves the previous checkpoint whole.
fn write_saved_run(path: &PathBuf, header: &Header, master: &TimeMaster) -> Result<(), String> {
    let Some(saved) = master.saved_run() else {
        return Ok(());
    };
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, encode(header, &saved))
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|e| format!("checkpoint file {}: {e}", path.display()))
}

fn status<'a>(run: &'a str, master: &'a TimeMaster, dt: f64) -> Status<'a> {
    let (phase, failure) = match master.phase() {
        Phase::Barrier => ("barrier", None),
        Phase::Running => ("running", None),
        Phase::Recovering => ("recovering", None),
        Phase::Restoring => ("restoring", None),
        Phase::Finished => ("finished", None),
        Phase::Failed(why) => ("failed", Some(why.as_str())),
    };
    Status {
        run,
        phase,
        failure,
        epoch: master.epoch(),
        lost: master.lost(),
        steps: master.steps(),
        dt,
        granted: master.granted(),
        participants: master.reports(),
        events: master.event_log(),
    }
}

fn read_event_log(path: &PathBuf) -> Result<Vec<ScheduledEvent>, String> {
    let text =
        std::fs::read_to_string(path).map_err(|e| format!("event log {}: {e}", path.display()))?;
    let events: Vec<ScheduledEvent> =
        serde_json::from_str(&text).map_err(|e| format!("event log {}: {e}", path.display()))?;
    skidsim_model::events::validate_events(&events)
        .map_err(|why| format!("event log {}: {why}", path.display()))?;
    Ok(events)
}

enum Inbound {
    Join(Query),
    Ready(Query),
    Progress(String, Vec<u8>),
    Checkpoint(String, Vec<u8>),
    Alive(String, u64, bool),
    Inject(Query),
    Status(Query),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging();
    let (keys, config, dt, saved) = match configure(&cli) {
        Ok(c) => c,
        Err(e) => {
            tracing::error!("time-master: {e}");
            return ExitCode::from(2);
        }
    };
    match serve(&cli, keys, config, dt, saved) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            tracing::error!("time-master: {e}");
            ExitCode::from(2)
        }
    }
}

/// Runs the master until the run ends; true if it completed.
fn serve(
    cli: &Cli,
    keys: Keys,
    config: MasterConfig,
    dt: f64,
    saved: Option<SavedRun>,
) -> Result<bool, String> {
    let zconfig = cli
        .service
        .network()
        .zenoh_config()
        .map_err(|e| e.to_string())?;
    let session = zenoh::open(zconfig).wait().map_err(|e| e.to_string())?;
    let (tx, rx) = channel();
    let t = tx.clone();
    let _progress = session
        .declare_subscriber(keys.progress_all())
        .callback(move |s| {
            let _ = t.send(Inbound::Progress(
                Keys::last_chunk(s.key_expr().as_str()).to_string(),
                s.payload().to_bytes().into_owned(),
            ));
        })
        .wait()
        .map_err(|e| e.to_string())?;
    let t = tx.clone();
    let _checkpoints = session
        .declare_subscriber(keys.checkpoint_all())
        .callback(move |s| {
            let _ = t.send(Inbound::Checkpoint(
                Keys::last_chunk(s.key_expr().as_str()).to_string(),
                s.payload().to_bytes().into_owned(),
            ));
        })
        .wait()
        .map_err(|e| e.to_string())?;
    let t = tx.clone();
    let _alive = session
        .liveliness()
        .declare_subscriber(keys.alive_all())
        .callback(move |s| {
            if let Some((name, instance)) = Keys::parse_alive(s.key_expr().as_str()) {
                let _ = t.send(Inbound::Alive(
                    name.to_string(),
                    instance,
                    s.kind() == SampleKind::Put,
                ));
            }
        })
        .wait()
        .map_err(|e| e.to_string())?;
    let t = tx.clone();
    let _ready = session
        .declare_queryable(keys.ready())
        .callback(move |q| drop(t.send(Inbound::Ready(q))))
        .wait()
        .map_err(|e| e.to_string())?;
    let t = tx.clone();
    let _inject = session
        .declare_queryable(keys.inject())
        .callback(move |q| drop(t.send(Inbound::Inject(q))))
        .wait()
        .map_err(|e| e.to_string())?;
    let t = tx.clone();
    let _status = session
        .declare_queryable(keys.status())
        .callback(move |q| drop(t.send(Inbound::Status(q))))
        .wait()
        .map_err(|e| e.to_string())?;
    let t = tx;
    let _join = session
        .declare_queryable(keys.join())
        .callback(move |q| drop(t.send(Inbound::Join(q))))
        .wait()
        .map_err(|e| e.to_string())?;
    let grants = session
        .declare_publisher(keys.grant())
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| e.to_string())?;
    let _token = session
        .liveliness()
        .declare_token(keys.alive(MASTER_NAME, std::process::id().into()))
        .wait()
        .map_err(|e| e.to_string())?;

    let run = keys.run().to_string();
    let header = Header {
        protocol: PROTOCOL_VERSION,
        run: run.clone(),
        source: MASTER_NAME.to_string(),
        step: 0,
        epoch: 0,
    };
    let join_deadline = Duration::from_secs_f64(cli.service.join_timeout);
    let expected: Vec<String> = config.expected.iter().map(|(n, _)| n.clone()).collect();
    let mut master = match saved {
        Some(saved) => {
            tracing::info!(
                "time-master: resuming from the checkpoint of step {}",
                saved.checkpoint.step
            );
            TimeMaster::resume(config, saved)
        }
        None => TimeMaster::new(config),
    };
    let start = Instant::now();
    let now_ms = || start.elapsed().as_millis() as u64;
    let mut next_tick = Instant::now();
    let mut alive: std::collections::BTreeSet<(String, u64)> = Default::default();
    let mut vanished: Vanished<(String, u64)> = Vanished::default();
    let mut waiting_sent: Option<MasterMessage> = None;
    tracing::info!(
        "time-master: run `{run}` on {:?}, waiting for {}",
        cli.service.listen,
        expected.join(", ")
    );

    let outcome = loop {
        match rx.recv_timeout(next_tick.saturating_duration_since(Instant::now())) {
            Ok(Inbound::Join(q)) => {
                let reply = match q
                    .payload()
                    .map(|p| decode::<JoinRequest>(&p.to_bytes(), &run))
                {
                    Some(Ok((h, req))) => {
                        // A new instance replaces one whose token is away: that one is gone
                        // without waiting out the grace.
                        let replaced = vanished.take_where(|(name, instance), _| {
                            *name == h.source && *instance != req.instance
                        });
                        for (name, instance) in replaced {
                            master.vanished(&name, instance, now_ms());
                        }
                        let reply = master.join(
                            &h.source,
                            h.protocol,
                            req.role,
                            req.blocking,
                            req.instance,
                            now_ms(),
                        );
                        match &reply {
                            JoinReply::Accepted(_) => tracing::info!(
                                "time-master: `{}` joined as {}",
                                h.source,
                                req.role.name()
                            ),
                            JoinReply::Refused(why) => {
                                tracing::warn!("time-master: refused a join: {why}")
                            }
                        }
                        reply
                    }
                    Some(Err(e)) => JoinReply::Refused(format!("join request not understood: {e}")),
                    None => JoinReply::Refused("join request without payload".into()),
                };
                let _ = q
                    .reply(q.key_expr().clone(), encode(&header, &reply))
                    .wait();
            }
            Ok(Inbound::Ready(q)) => {
                let answer: Result<(), String> =
                    match q.payload().map(|p| decode::<()>(&p.to_bytes(), &run)) {
                        Some(Ok((h, ()))) => master.ready(&h.source, h.epoch, now_ms()),
                        Some(Err(e)) => Err(format!("ready report not understood: {e}")),
                        None => Err("ready report without payload".into()),
                    };
                let _ = q
                    .reply(q.key_expr().clone(), encode(&header, &answer))
                    .wait();
            }
            Ok(Inbound::Progress(name, bytes)) => match decode::<Progress>(&bytes, &run) {
                Ok((h, p)) if h.source == name => master.progress(&name, h.epoch, p, now_ms()),
                Ok((h, _)) => tracing::warn!(
                    "time-master: progress of `{name}` sent by `{}`: ignored",
                    h.source
                ),
                Err(e) => tracing::warn!("time-master: progress of `{name}` not understood: {e}"),
            },
            Ok(Inbound::Checkpoint(name, bytes)) => match decode::<Snapshot>(&bytes, &run) {
                Ok((h, snapshot)) if h.source == name => {
                    match master.checkpoint(&name, h.epoch, h.step, snapshot.state) {
                        Ok(Some(checkpoint)) => {
                            let step = checkpoint.step;
                            tracing::debug!("time-master: checkpoint of step {step}");
                            if let Some(path) = &cli.checkpoint_file {
                                write_saved_run(path, &header, &master)?;
                            }
                            if let Some(dir) = &cli.keep_checkpoints {
                                let path = SavedRun::kept_file(dir, step);
                                write_saved_run(&path, &header, &master)?;
                            }
                        }
                        Ok(None) => {}
                        Err(why) => tracing::warn!("time-master: {why}: ignored"),
                    }
                }
                Ok((h, _)) => tracing::warn!(
                    "time-master: snapshot of `{name}` sent by `{}`: ignored",
                    h.source
                ),
                Err(e) => tracing::warn!("time-master: snapshot of `{name}` not understood: {e}"),
            },
            Ok(Inbound::Inject(q)) => {
                let payload = q
                    .payload()
                    .map(|p| p.to_bytes().into_owned())
                    .unwrap_or_default();
                let (reply, placed) = handle_inject(&mut master, dt, &payload);
                match placed {
                    Some(e) => {
                        tracing::info!("time-master: injected {:?} at step {}", e.event, e.step);
                        if let Some(path) = &cli.checkpoint_file {
                            write_saved_run(path, &header, &master)?;
                        }
                    }
                    None => tracing::warn!(
                        "time-master: refused an injection: {}",
                        reply.error.as_deref().unwrap_or("")
                    ),
                }
                let json = serde_json::to_vec(&reply).expect("replies serialise");
                let _ = q.reply(q.key_expr().clone(), json).wait();
            }
            Ok(Inbound::Status(q)) => {
                let json =
                    serde_json::to_vec(&status(&run, &master, dt)).expect("status serialises");
                let _ = q.reply(q.key_expr().clone(), json).wait();
            }
            Ok(Inbound::Alive(name, instance, true)) => {
                let key = (name, instance);
                if let Some(away) = vanished.came_back(&key, Instant::now()) {
                    tracing::info!(
                        "time-master: `{}`'s liveliness token is back after {away:?}",
                        key.0
                    );
                }
                alive.insert(key);
            }
            Ok(Inbound::Alive(name, instance, false)) => {
                tracing::info!(
                    "time-master: `{name}`'s liveliness token vanished: it counts as gone unless \
                     it is back within {TOKEN_GRACE:?}"
                );
                let key = (name, instance);
                alive.remove(&key);
                vanished.vanished(key, Instant::now());
            }
            Err(RecvTimeoutError::Timeout) => {
                next_tick = Instant::now() + Duration::from_millis(20);
                for (name, instance) in vanished.gone(Instant::now()) {
                    master.vanished(&name, instance, now_ms());
                }
                if *master.phase() == Phase::Barrier && start.elapsed() > join_deadline {
                    master.fail(format!(
                        "the readiness barrier was not reached within {join_deadline:?}"
                    ));
                }
                master.check_timeouts(now_ms());
                waiting_sent = None;
            }
            Err(RecvTimeoutError::Disconnected) => break false,
        }
        // What the run waits for goes out at every tick, and at once when it changes.
        let waiting = master.waiting_message();
        if let Some(message) = waiting.as_ref().filter(|_| waiting != waiting_sent) {
            let header = Header {
                epoch: master.epoch(),
                ..header.clone()
            };
            let _ = grants.put(encode(&header, message)).wait();
            waiting_sent = waiting;
        }
        master.pace(now_ms());
        while let Some(msg) = master.poll() {
            let header = Header {
                step: master.granted(),
                epoch: master.epoch(),
                ..header.clone()
            };
            grants
                .put(encode(&header, &msg))
                .wait()
                .map_err(|e| e.to_string())?;
            match msg {
                MasterMessage::Finished(_) => break,
                MasterMessage::Abort(_) => break,
                _ => {}
            }
        }
        match master.phase() {
            Phase::Finished => break true,
            Phase::Failed(why) => {
                tracing::error!("time-master: run failed: {why}");
                break false;
            }
            _ => {}
        }
    };

    if let Some(path) = &cli.event_log {
        let text = serde_json::to_string_pretty(master.event_log()).expect("events serialise");
        std::fs::write(path, text).map_err(|e| format!("event log {}: {e}", path.display()))?;
    }
    if master.restores() > 0 {
        tracing::info!(
            "time-master: the run went back to a checkpoint {} time(s)",
            master.restores()
        );
    }
    for report in master.reports() {
        let p = &report.progress;
        tracing::info!(
            "time-master: {} ({}): next step {}, finished {}, rejected {}{}",
            report.name,
            report.role.name(),
            p.next_step,
            p.finished,
            p.rejected,
            p.digest
                .as_ref()
                .map(|d| format!(", digest {d}"))
                .unwrap_or_default()
        );
    }
    // Let the participants read the end before the session closes.
    let linger = Instant::now() + Duration::from_secs(2);
    while alive.iter().any(|(n, _)| n != MASTER_NAME) && Instant::now() < linger {
        if let Ok(Inbound::Alive(name, instance, false)) =
            rx.recv_timeout(Duration::from_millis(50))
        {
            alive.remove(&(name, instance));
        }
    }
    let _ = session.close().wait();
    Ok(outcome)
}
