//! The time-master service: reads the scenario, admits the participants, holds them at the
//! readiness barrier, grants steps conservatively, keeps the event log, watches liveliness and
//! heartbeats, and ends the run. The decisions are [`TimeMaster`]'s; this is its Zenoh shell.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::mpsc::{channel, RecvTimeoutError};
use std::time::{Duration, Instant};

use clap::Parser;
use skidsim_lockstep::access::{parse_participants, Credentials, DEFAULT_PARTICIPANTS};
use skidsim_lockstep::inject::{handle_inject, Status};
use skidsim_lockstep::keys::{Keys, MASTER_NAME};
use skidsim_lockstep::master::{MasterConfig, Phase, TimeMaster};
use skidsim_lockstep::service::{init_logging, ServiceArgs, EXIT_CODES};
use skidsim_lockstep::wire::{
    decode, encode, Header, JoinReply, JoinRequest, MasterMessage, Progress, RunConfig,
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
    #[arg(long, env = "SKIDSIM_SCENARIO")]
    scenario: PathBuf,
    /// Replay this event log (JSON, as written by --event-log) instead of the scenario's events.
    #[arg(long)]
    events: Option<PathBuf>,
    /// Write the run's event log (JSON) here at the end.
    #[arg(long, env = "SKIDSIM_EVENT_LOG")]
    event_log: Option<PathBuf>,
    /// How many steps grants may run ahead of the slowest participant.
    #[arg(long, default_value_t = 4096, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    window: u64,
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

/// Everything the run's configuration needs, or the message that says what is wrong.
fn configure(cli: &Cli) -> Result<(Keys, MasterConfig, f64), String> {
    let keys = Keys::new(&cli.service.run_id).map_err(|e| e.to_string())?;
    let scenario = Scenario::load(&cli.scenario).map_err(|e| e.to_string())?;
    let scenario_toml = std::fs::read_to_string(&cli.scenario)
        .map_err(|e| format!("{}: {e}", cli.scenario.display()))?;
    let events = match &cli.events {
        Some(path) => read_event_log(path)?,
        None => scenario.events.clone(),
    };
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
    };
    let config = MasterConfig {
        run,
        expected,
        heartbeat_timeout_ms: cli.heartbeat_timeout_ms,
    };
    Ok((keys, config, scenario.dt))
}

fn status<'a>(run: &'a str, master: &'a TimeMaster, dt: f64) -> Status<'a> {
    let (phase, failure) = match master.phase() {
        Phase::Barrier => ("barrier", None),
        Phase::Running => ("running", None),
        Phase::Finished => ("finished", None),
        Phase::Failed(why) => ("failed", Some(why.as_str())),
    };
    Status {
        run,
        phase,
        failure,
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
    Alive(String, bool),
    Inject(Query),
    Status(Query),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging();
    let (keys, config, dt) = match configure(&cli) {
        Ok(c) => c,
        Err(e) => {
            tracing::error!("time-master: {e}");
            return ExitCode::from(2);
        }
    };
    match serve(&cli, keys, config, dt) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            tracing::error!("time-master: {e}");
            ExitCode::from(2)
        }
    }
}

/// Runs the master until the run ends; true if it completed.
fn serve(cli: &Cli, keys: Keys, config: MasterConfig, dt: f64) -> Result<bool, String> {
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
    let _alive = session
        .liveliness()
        .declare_subscriber(keys.alive_all())
        .callback(move |s| {
            let _ = t.send(Inbound::Alive(
                Keys::last_chunk(s.key_expr().as_str()).to_string(),
                s.kind() == SampleKind::Put,
            ));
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
        .declare_token(keys.alive(MASTER_NAME))
        .wait()
        .map_err(|e| e.to_string())?;

    let run = keys.run().to_string();
    let header = Header {
        protocol: PROTOCOL_VERSION,
        run: run.clone(),
        source: MASTER_NAME.to_string(),
        step: 0,
    };
    let join_deadline = Duration::from_secs_f64(cli.service.join_timeout);
    let expected: Vec<String> = config.expected.iter().map(|(n, _)| n.clone()).collect();
    let mut master = TimeMaster::new(config);
    let start = Instant::now();
    let now_ms = || start.elapsed().as_millis() as u64;
    let mut next_tick = Instant::now();
    let mut alive: std::collections::BTreeSet<String> = Default::default();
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
                        let reply =
                            master.join(&h.source, h.protocol, req.role, req.blocking, now_ms());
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
                        Some(Ok((h, ()))) => master.ready(&h.source, now_ms()),
                        Some(Err(e)) => Err(format!("ready report not understood: {e}")),
                        None => Err("ready report without payload".into()),
                    };
                let _ = q
                    .reply(q.key_expr().clone(), encode(&header, &answer))
                    .wait();
            }
            Ok(Inbound::Progress(name, bytes)) => match decode::<Progress>(&bytes, &run) {
                Ok((h, p)) if h.source == name => master.progress(&name, p, now_ms()),
                Ok((h, _)) => tracing::warn!(
                    "time-master: progress of `{name}` sent by `{}`: ignored",
                    h.source
                ),
                Err(e) => tracing::warn!("time-master: progress of `{name}` not understood: {e}"),
            },
            Ok(Inbound::Inject(q)) => {
                let payload = q
                    .payload()
                    .map(|p| p.to_bytes().into_owned())
                    .unwrap_or_default();
                let (reply, placed) = handle_inject(&mut master, dt, &payload);
                match placed {
                    Some(e) => {
                        tracing::info!("time-master: injected {:?} at step {}", e.event, e.step)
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
            Ok(Inbound::Alive(name, true)) => {
                alive.insert(name);
            }
            Ok(Inbound::Alive(name, false)) => {
                alive.remove(&name);
                master.vanished(&name);
            }
            Err(RecvTimeoutError::Timeout) => {
                next_tick = Instant::now() + Duration::from_millis(20);
                if *master.phase() == Phase::Barrier {
                    let _ = grants.put(encode(&header, &MasterMessage::Barrier)).wait();
                    if start.elapsed() > join_deadline {
                        master.fail(format!(
                            "the readiness barrier was not reached within {join_deadline:?}"
                        ));
                    }
                }
                master.check_heartbeats(now_ms());
            }
            Err(RecvTimeoutError::Disconnected) => break false,
        }
        while let Some(msg) = master.poll() {
            let header = Header {
                step: master.granted(),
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
    while alive.iter().any(|n| n != MASTER_NAME) && Instant::now() < linger {
        if let Ok(Inbound::Alive(name, false)) = rx.recv_timeout(Duration::from_millis(50)) {
            alive.remove(&name);
        }
    }
    let _ = session.close().wait();
    Ok(outcome)
}
