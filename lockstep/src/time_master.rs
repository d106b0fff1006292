//! The time-master's Zenoh shell: the queryables (join, ready, inject, status), the
//! subscriptions (progress, checkpoints, liveliness), the grant publisher and the run files
//! around [`TimeMaster`], whose decisions these are. The `time-master` binary parses its
//! command line into a [`MasterRun`] and calls [`serve`]; a test can do the same in one process.

use std::path::PathBuf;
use std::sync::mpsc::{channel, RecvTimeoutError};
use std::time::{Duration, Instant};

use skidsim_protocol::inject::Status;
use skidsim_protocol::keys::{Keys, MASTER_NAME};
use skidsim_protocol::saved::{kept_file, write_event_log, SavedRun};
use skidsim_protocol::seal::{open_from, unsealed};
use skidsim_protocol::wire::{
    decode, decode_header_of_any_run, encode, Header, JoinReply, JoinRequest, MasterMessage,
    Progress, ReadyReply, Snapshot, WireError, PROTOCOL_VERSION,
};
use zenoh::qos::CongestionControl;
use zenoh::query::Query;
use zenoh::sample::SampleKind;
use zenoh::Wait;

use crate::liveliness::{Vanished, TOKEN_GRACE};
use crate::master::{MasterConfig, Phase, TimeMaster};
use crate::network::NetworkOptions;
use crate::rejections::{reason_of, Rejections};

/// Where a run's files go.
#[derive(Clone, Debug, Default)]
pub struct RunFiles {
    /// The last checkpoint and the event log, rewritten at every checkpoint and injection, for
    /// a time-master that resumes the run.
    pub checkpoint_file: Option<PathBuf>,
    /// Every checkpoint, one file each, for runs forked from this one.
    pub keep_checkpoints: Option<PathBuf>,
    /// The run's event log, written at the end.
    pub event_log: Option<PathBuf>,
    /// What the time-master did, written at the end (JSON: `restores`, `stalls`), for the
    /// summary of a supervisor.
    pub report: Option<PathBuf>,
}

/// A run for the time-master to serve.
pub struct MasterRun {
    pub network: NetworkOptions,
    pub keys: Keys,
    pub config: MasterConfig,
    /// The scenario's control period, for injections given in seconds.
    pub dt: f64,
    /// The saved run to resume, if any.
    pub saved: Option<SavedRun>,
    /// How long the participants have to join.
    pub join_timeout: Duration,
    pub files: RunFiles,
}

/// Writes what a new time-master would need to resume the run, once a checkpoint exists. A
/// file that cannot be written (a full disk, an unwritable folder) fails the run, naming it:
/// the previous file stays whole, so the run can be resumed from it once the disk is fixed.
fn save(master: &mut TimeMaster, path: &std::path::Path, run: &str) {
    if let Some(Err(why)) = master.saved_run().map(|saved| saved.write(path, run)) {
        tracing::error!("time-master: {why}");
        master.fail(format!("cannot save the run: {why}"));
    }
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

enum Inbound {
    Join(Query),
    Ready(Query),
    Progress(String, Vec<u8>),
    Checkpoint(String, Vec<u8>),
    Alive(String, u64, bool),
    Inject(Query),
    Status(Query),
}

/// A participant's sealed message, opened with the key of the instance that joined under the
/// name it claims, and decoded.
fn open_participant<B: serde::de::DeserializeOwned + serde::Serialize>(
    master: &TimeMaster,
    frame: &[u8],
    run: &str,
) -> Result<(Header, B), WireError> {
    let message = open_from(frame, run, |name| master.sender_key(name).map(|(_, k)| k))?;
    decode(message, run)
}

/// The sender a rejected message claims, for the count by sender.
fn claimed_sender(frame: &[u8]) -> String {
    unsealed(frame)
        .and_then(decode_header_of_any_run)
        .map_or_else(|_| "?".into(), |(h, _)| h.source.to_string())
}

/// Runs the master until the run ends; true if it completed.
pub fn serve(run: MasterRun) -> Result<bool, String> {
    let MasterRun {
        network,
        keys,
        config,
        dt,
        saved,
        join_timeout,
        files,
    } = run;
    let zconfig = network.zenoh_config().map_err(|e| e.to_string())?;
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
    let join_deadline = join_timeout;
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
    let seal = master.master_key();
    let mut rejections = Rejections::new(MASTER_NAME);
    tracing::info!(
        "time-master: run `{run}` on {:?}, waiting for {}",
        network.listen,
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
                let payload = q.payload().map(|p| p.to_bytes().into_owned());
                let answer = match payload
                    .as_deref()
                    .map(|p| open_participant(&master, p, &run))
                {
                    Some(Ok((h, ()))) => master.ready(&h.source, h.epoch, now_ms()),
                    Some(Err(e)) => {
                        let sender = claimed_sender(payload.as_deref().unwrap_or_default());
                        rejections.add(reason_of(&e), &sender, || format!("a ready report: {e}"));
                        ReadyReply::Refused(format!("ready report not accepted: {e}"))
                    }
                    None => ReadyReply::Refused("ready report without payload".into()),
                };
                let _ = q
                    .reply(q.key_expr().clone(), seal.seal(encode(&header, &answer)))
                    .wait();
            }
            Ok(Inbound::Progress(name, bytes)) => {
                match open_participant::<Progress>(&master, &bytes, &run) {
                    Ok((h, p)) if h.source == name => master.progress(&name, h.epoch, p, now_ms()),
                    Ok((h, _)) => rejections.add("unexpected source", &h.source, || {
                        format!("progress of `{name}` sent by `{}`", h.source)
                    }),
                    Err(e) => rejections.add(reason_of(&e), &claimed_sender(&bytes), || {
                        format!("progress of `{name}`: {e}")
                    }),
                }
            }
            Ok(Inbound::Checkpoint(name, bytes)) => {
                match open_participant::<Snapshot>(&master, &bytes, &run) {
                    Ok((h, snapshot)) if h.source == name => {
                        match master.checkpoint(&name, h.epoch, h.step, snapshot.state) {
                            Ok(Some(checkpoint)) => {
                                let step = checkpoint.step;
                                tracing::debug!("time-master: checkpoint of step {step}");
                                if let Some(path) = &files.checkpoint_file {
                                    save(&mut master, path, &run);
                                }
                                if let Some(dir) = &files.keep_checkpoints {
                                    save(&mut master, &kept_file(dir, step), &run);
                                }
                            }
                            Ok(None) => {}
                            Err(why) => tracing::warn!("time-master: {why}: ignored"),
                        }
                    }
                    Ok((h, _)) => rejections.add("unexpected source", &h.source, || {
                        format!("snapshot of `{name}` sent by `{}`", h.source)
                    }),
                    Err(e) => rejections.add(reason_of(&e), &claimed_sender(&bytes), || {
                        format!("snapshot of `{name}`: {e}")
                    }),
                }
            }
            Ok(Inbound::Inject(q)) => {
                let payload = q
                    .payload()
                    .map(|p| p.to_bytes().into_owned())
                    .unwrap_or_default();
                let (reply, placed) = master.handle_inject(dt, &payload);
                match placed {
                    Some(e) => {
                        tracing::info!("time-master: injected {:?} at step {}", e.event, e.step);
                        if let Some(path) = &files.checkpoint_file {
                            save(&mut master, path, &run);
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
        if crate::termination::requested() {
            master.fail("the time-master was stopped by a signal".into());
        }
        // What the run waits for goes out at every tick, and at once when it changes.
        let waiting = master.waiting_message();
        if let Some(message) = waiting.as_ref().filter(|_| waiting != waiting_sent) {
            let header = Header {
                epoch: master.epoch(),
                ..header.clone()
            };
            let _ = grants.put(seal.seal(encode(&header, message))).wait();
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
                .put(seal.seal(encode(&header, &msg)))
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

    rejections.summarise();
    if let Some(path) = &files.event_log {
        write_event_log(path, master.event_log())?;
    }
    if let Some(path) = &files.report {
        let json = serde_json::json!({ "restores": master.restores(), "stalls": master.stalls() });
        skidsim_protocol::durable::write_atomically(path, format!("{json}\n").as_bytes())
            .map_err(|e| format!("{}: {e}", path.display()))?;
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
