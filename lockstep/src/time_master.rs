//! The time-master's Zenoh shell: the queryables (join, ready, inject, status), the
//! subscriptions (progress, checkpoints, liveliness), the grant publisher and the run files
//! around [`TimeMaster`], whose decisions these are. The `time-master` binary parses its
//! command line into a [`MasterRun`] and calls [`serve`]; a test can do the same in one process.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

use skidsim_protocol::inject::Status;
use skidsim_protocol::keys::{Keys, MASTER_NAME};
use skidsim_protocol::saved::{kept_file, write_event_log, KeptCheckpoints, SavedRun};
use skidsim_protocol::seal::{open_from, unsealed, SealKey};
use skidsim_protocol::wire::{
    decode, decode_header_of_any_run, encode, Header, JoinReply, JoinRequest, MasterMessage,
    Progress, ReadyReply, Snapshot, WireError, PROTOCOL_VERSION,
};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::{Query, Queryable};
use zenoh::sample::SampleKind;
use zenoh::Wait;

use crate::liveliness::{Vanished, TOKEN_GRACE};
use crate::master::{MasterConfig, Phase, TimeMaster};
use crate::network::NetworkOptions;
use crate::rejections::{reason_of, Rejections};

/// How often the time-master checks its timeouts and sends again what the run waits for.
const TICK: Duration = Duration::from_millis(20);

/// Where a run's files go.
#[derive(Clone, Debug, Default)]
pub struct RunFiles {
    /// The last checkpoint and the event log, rewritten at every checkpoint and injection, for
    /// a time-master that resumes the run.
    pub checkpoint_file: Option<PathBuf>,
    /// Checkpoints (every one, or those of some steps), one file each, for runs forked from
    /// this one.
    pub keep_checkpoints: Option<KeptCheckpoints>,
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

/// The run's Zenoh side: the session, what it subscribes and answers (each forwarding to one
/// channel as [`Inbound`]), the grant publisher and the master's liveliness token. Dropped, the
/// declarations are undone.
struct Endpoints {
    session: zenoh::Session,
    inbound: Receiver<Inbound>,
    grants: Publisher<'static>,
    _subscribers: Vec<Subscriber<()>>,
    _queryables: Vec<Queryable<()>>,
    _token: LivelinessToken,
}

fn zerr(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// Forwards the samples published under `key` as `wrap(name, payload)`, where the name is the
/// key's last chunk (the sender's, as its key claims).
fn forward_samples(
    session: &zenoh::Session,
    key: String,
    tx: &Sender<Inbound>,
    wrap: fn(String, Vec<u8>) -> Inbound,
) -> Result<Subscriber<()>, String> {
    let tx = tx.clone();
    session
        .declare_subscriber(key)
        .callback(move |s| {
            let _ = tx.send(wrap(
                Keys::last_chunk(s.key_expr().as_str()).to_string(),
                s.payload().to_bytes().into_owned(),
            ));
        })
        .wait()
        .map_err(zerr)
}

/// Forwards the queries on `key` as `wrap(query)`.
fn forward_queries(
    session: &zenoh::Session,
    key: String,
    tx: &Sender<Inbound>,
    wrap: fn(Query) -> Inbound,
) -> Result<Queryable<()>, String> {
    let tx = tx.clone();
    session
        .declare_queryable(key)
        .callback(move |q| drop(tx.send(wrap(q))))
        .wait()
        .map_err(zerr)
}

/// Opens the session and declares everything the time-master listens to and publishes.
fn open_endpoints(network: &NetworkOptions, keys: &Keys) -> Result<Endpoints, String> {
    let zconfig = network.zenoh_config().map_err(zerr)?;
    let session = zenoh::open(zconfig).wait().map_err(zerr)?;
    let (tx, inbound) = channel();
    let progress = forward_samples(&session, keys.progress_all(), &tx, Inbound::Progress)?;
    let checkpoints = forward_samples(&session, keys.checkpoint_all(), &tx, Inbound::Checkpoint)?;
    let t = tx.clone();
    let alive = session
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
        .map_err(zerr)?;
    let queryables = vec![
        forward_queries(&session, keys.ready(), &tx, Inbound::Ready)?,
        forward_queries(&session, keys.inject(), &tx, Inbound::Inject)?,
        forward_queries(&session, keys.status(), &tx, Inbound::Status)?,
        forward_queries(&session, keys.join(), &tx, Inbound::Join)?,
    ];
    let grants = session
        .declare_publisher(keys.grant())
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(zerr)?;
    let token = session
        .liveliness()
        .declare_token(keys.alive(MASTER_NAME, std::process::id().into()))
        .wait()
        .map_err(zerr)?;
    Ok(Endpoints {
        session,
        inbound,
        grants,
        _subscribers: vec![progress, checkpoints, alive],
        _queryables: queryables,
        _token: token,
    })
}

/// The time-master's shell around [`TimeMaster`]: turns each inbound message into a call of the
/// state machine and its decisions into replies, grants and files.
struct Shell {
    run: String,
    /// The header of what the time-master sends (its step and epoch set per message).
    header: Header,
    master: TimeMaster,
    seal: SealKey,
    dt: f64,
    files: RunFiles,
    start: Instant,
    join_timeout: Duration,
    /// The liveliness tokens present, and those away within their grace.
    alive: BTreeSet<(String, u64)>,
    vanished: Vanished<(String, u64)>,
    /// What the run waits for, as last sent.
    waiting_sent: Option<MasterMessage>,
    rejections: Rejections,
}

impl Shell {
    fn new(
        run: String,
        master: TimeMaster,
        dt: f64,
        files: RunFiles,
        join_timeout: Duration,
    ) -> Shell {
        Shell {
            header: Header {
                protocol: PROTOCOL_VERSION,
                run: run.clone(),
                source: MASTER_NAME.to_string(),
                step: 0,
                epoch: 0,
            },
            run,
            seal: master.master_key(),
            master,
            dt,
            files,
            start: Instant::now(),
            join_timeout,
            alive: Default::default(),
            vanished: Vanished::default(),
            waiting_sent: None,
            rejections: Rejections::new(MASTER_NAME),
        }
    }

    fn now_ms(&self) -> u64 {
        self.start.elapsed().as_millis() as u64
    }

    /// Hands one inbound message to the state machine.
    fn handle(&mut self, inbound: Inbound) {
        match inbound {
            Inbound::Join(q) => self.on_join(q),
            Inbound::Ready(q) => self.on_ready(q),
            Inbound::Progress(name, bytes) => self.on_progress(name, &bytes),
            Inbound::Checkpoint(name, bytes) => self.on_checkpoint(name, &bytes),
            Inbound::Inject(q) => self.on_inject(q),
            Inbound::Status(q) => self.on_status(q),
            Inbound::Alive(name, instance, true) => self.on_token_back((name, instance)),
            Inbound::Alive(name, instance, false) => self.on_token_gone((name, instance)),
        }
    }

    fn on_join(&mut self, q: Query) {
        let reply = match q
            .payload()
            .map(|p| decode::<JoinRequest>(&p.to_bytes(), &self.run))
        {
            Some(Ok((h, req))) => self.join(&h, &req),
            Some(Err(e)) => JoinReply::Refused(format!("join request not understood: {e}")),
            None => JoinReply::Refused("join request without payload".into()),
        };
        let _ = q
            .reply(q.key_expr().clone(), encode(&self.header, &reply))
            .wait();
    }

    fn join(&mut self, h: &Header, req: &JoinRequest) -> JoinReply {
        // A new instance replaces one whose token is away: that one is gone without waiting out
        // the grace.
        let replaced = self
            .vanished
            .take_where(|(name, instance), _| *name == h.source && *instance != req.instance);
        for (name, instance) in replaced {
            self.master.vanished(&name, instance, self.now_ms());
        }
        let reply = self.master.join(
            &h.source,
            h.protocol,
            req.role,
            req.blocking,
            req.instance,
            self.now_ms(),
        );
        match &reply {
            JoinReply::Accepted(_) => {
                tracing::info!("time-master: `{}` joined as {}", h.source, req.role.name())
            }
            JoinReply::Refused(why) => tracing::warn!("time-master: refused a join: {why}"),
        }
        reply
    }

    fn on_ready(&mut self, q: Query) {
        let payload = q.payload().map(|p| p.to_bytes().into_owned());
        let answer = match payload
            .as_deref()
            .map(|p| open_participant(&self.master, p, &self.run))
        {
            Some(Ok((h, ()))) => self.master.ready(&h.source, h.epoch, self.now_ms()),
            Some(Err(e)) => {
                let sender = claimed_sender(payload.as_deref().unwrap_or_default());
                self.rejections
                    .add(reason_of(&e), &sender, || format!("a ready report: {e}"));
                ReadyReply::Refused(format!("ready report not accepted: {e}"))
            }
            None => ReadyReply::Refused("ready report without payload".into()),
        };
        let _ = q
            .reply(
                q.key_expr().clone(),
                self.seal.seal(encode(&self.header, &answer)),
            )
            .wait();
    }

    fn on_progress(&mut self, name: String, bytes: &[u8]) {
        match open_participant::<Progress>(&self.master, bytes, &self.run) {
            Ok((h, p)) if h.source == name => {
                let now = self.now_ms();
                self.master.progress(&name, h.epoch, p, now)
            }
            Ok((h, _)) => self.rejections.add("unexpected source", &h.source, || {
                format!("progress of `{name}` sent by `{}`", h.source)
            }),
            Err(e) => self
                .rejections
                .add(reason_of(&e), &claimed_sender(bytes), || {
                    format!("progress of `{name}`: {e}")
                }),
        }
    }

    fn on_checkpoint(&mut self, name: String, bytes: &[u8]) {
        match open_participant::<Snapshot>(&self.master, bytes, &self.run) {
            Ok((h, snapshot)) if h.source == name => {
                let complete = self
                    .master
                    .checkpoint(&name, h.epoch, h.step, snapshot.state)
                    .map(|checkpoint| checkpoint.map(|c| c.step));
                match complete {
                    Ok(Some(step)) => self.save_checkpoint(step),
                    Ok(None) => {}
                    Err(why) => tracing::warn!("time-master: {why}: ignored"),
                }
            }
            Ok((h, _)) => self.rejections.add("unexpected source", &h.source, || {
                format!("snapshot of `{name}` sent by `{}`", h.source)
            }),
            Err(e) => self
                .rejections
                .add(reason_of(&e), &claimed_sender(bytes), || {
                    format!("snapshot of `{name}`: {e}")
                }),
        }
    }

    /// A checkpoint complete: the file to resume from, and a kept copy for forks.
    fn save_checkpoint(&mut self, step: u64) {
        tracing::debug!("time-master: checkpoint of step {step}");
        if let Some(path) = &self.files.checkpoint_file {
            save(&mut self.master, path, &self.run);
        }
        if let Some(kept) = self
            .files
            .keep_checkpoints
            .as_ref()
            .filter(|k| k.keeps(step))
        {
            save(&mut self.master, &kept_file(&kept.dir, step), &self.run);
        }
    }

    fn on_inject(&mut self, q: Query) {
        let payload = q
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        let (reply, placed) = self.master.handle_inject(self.dt, &payload);
        match placed {
            Some(e) => {
                tracing::info!("time-master: injected {:?} at step {}", e.event, e.step);
                if let Some(path) = &self.files.checkpoint_file {
                    save(&mut self.master, path, &self.run);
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

    fn on_status(&self, q: Query) {
        let json = serde_json::to_vec(&status(&self.run, &self.master, self.dt))
            .expect("status serialises");
        let _ = q.reply(q.key_expr().clone(), json).wait();
    }

    fn on_token_back(&mut self, key: (String, u64)) {
        if let Some(away) = self.vanished.came_back(&key, Instant::now()) {
            tracing::info!(
                "time-master: `{}`'s liveliness token is back after {away:?}",
                key.0
            );
        }
        self.alive.insert(key);
    }

    fn on_token_gone(&mut self, key: (String, u64)) {
        tracing::info!(
            "time-master: `{}`'s liveliness token vanished: it counts as gone unless it is back \
             within {TOKEN_GRACE:?}",
            key.0
        );
        self.alive.remove(&key);
        self.vanished.vanished(key, Instant::now());
    }

    /// The periodic checks: tokens away past their grace, the join deadline, the timeouts; what
    /// the run waits for goes out again.
    fn on_tick(&mut self) {
        for (name, instance) in self.vanished.gone(Instant::now()) {
            self.master.vanished(&name, instance, self.now_ms());
        }
        if *self.master.phase() == Phase::Barrier && self.start.elapsed() > self.join_timeout {
            self.master.fail(format!(
                "the readiness barrier was not reached within {:?}",
                self.join_timeout
            ));
        }
        self.master.check_timeouts(self.now_ms());
        self.waiting_sent = None;
    }

    /// Sends what the state machine decided: what the run waits for (at every tick, and at once
    /// when it changes), then the grants and the end.
    fn send_effects(&mut self, grants: &Publisher<'_>) -> Result<(), String> {
        let waiting = self.master.waiting_message();
        if let Some(message) = waiting.as_ref().filter(|_| waiting != self.waiting_sent) {
            let header = Header {
                epoch: self.master.epoch(),
                ..self.header.clone()
            };
            let _ = grants.put(self.seal.seal(encode(&header, message))).wait();
            self.waiting_sent = waiting;
        }
        self.master.pace(self.now_ms());
        while let Some(msg) = self.master.poll() {
            let header = Header {
                step: self.master.granted(),
                epoch: self.master.epoch(),
                ..self.header.clone()
            };
            grants
                .put(self.seal.seal(encode(&header, &msg)))
                .wait()
                .map_err(zerr)?;
            if matches!(msg, MasterMessage::Finished(_) | MasterMessage::Abort(_)) {
                break;
            }
        }
        Ok(())
    }

    /// Whether the run is over, and if so whether it completed.
    fn outcome(&self) -> Option<bool> {
        match self.master.phase() {
            Phase::Finished => Some(true),
            Phase::Failed(why) => {
                tracing::error!("time-master: run failed: {why}");
                Some(false)
            }
            _ => None,
        }
    }

    /// After the run: the rejections' summary, the event log and the report, and what each
    /// participant reported, logged.
    fn write_end(&mut self) -> Result<(), String> {
        self.rejections.summarise();
        if let Some(path) = &self.files.event_log {
            write_event_log(path, self.master.event_log())?;
        }
        if let Some(path) = &self.files.report {
            let json = serde_json::json!({
                "restores": self.master.restores(),
                "stalls": self.master.stalls(),
            });
            skidsim_protocol::durable::write_atomically(path, format!("{json}\n").as_bytes())
                .map_err(|e| format!("{}: {e}", path.display()))?;
        }
        if self.master.restores() > 0 {
            tracing::info!(
                "time-master: the run went back to a checkpoint {} time(s)",
                self.master.restores()
            );
        }
        for report in self.master.reports() {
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
        Ok(())
    }

    /// Lets the participants read the end before the session closes: waits (2 s at most) for
    /// their tokens to go.
    fn linger(&mut self, inbound: &Receiver<Inbound>) {
        let linger = Instant::now() + Duration::from_secs(2);
        while self.alive.iter().any(|(n, _)| n != MASTER_NAME) && Instant::now() < linger {
            if let Ok(Inbound::Alive(name, instance, false)) =
                inbound.recv_timeout(Duration::from_millis(50))
            {
                self.alive.remove(&(name, instance));
            }
        }
    }
}

/// The state machine of the run: a new one, or one resumed from a saved run.
fn start_master(config: MasterConfig, saved: Option<SavedRun>) -> TimeMaster {
    match saved {
        Some(saved) => {
            tracing::info!(
                "time-master: resuming from the checkpoint of step {}",
                saved.checkpoint.step
            );
            TimeMaster::resume(config, saved)
        }
        None => TimeMaster::new(config),
    }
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
    let endpoints = open_endpoints(&network, &keys)?;
    let expected: Vec<String> = config.expected.iter().map(|(n, _)| n.clone()).collect();
    let master = start_master(config, saved);
    let mut shell = Shell::new(keys.run().to_string(), master, dt, files, join_timeout);
    tracing::info!(
        "time-master: run `{}` on {:?}, waiting for {}",
        shell.run,
        network.listen,
        expected.join(", ")
    );
    let mut next_tick = Instant::now();
    let outcome = loop {
        match endpoints
            .inbound
            .recv_timeout(next_tick.saturating_duration_since(Instant::now()))
        {
            Ok(inbound) => shell.handle(inbound),
            Err(RecvTimeoutError::Timeout) => {
                next_tick = Instant::now() + TICK;
                shell.on_tick();
            }
            Err(RecvTimeoutError::Disconnected) => break false,
        }
        if crate::termination::requested() {
            shell
                .master
                .fail("the time-master was stopped by a signal".into());
        }
        shell.send_effects(&endpoints.grants)?;
        if let Some(completed) = shell.outcome() {
            break completed;
        }
    };
    shell.write_end()?;
    shell.linger(&endpoints.inbound);
    let _ = endpoints.session.close().wait();
    Ok(outcome)
}
