//! The participant runtime: joins a run, passes the readiness barrier, hands its service the
//! inputs of step k exactly when all of them are there, publishes its outputs for k, reports
//! progress (which is also its heartbeat), and stops when the time-master says so.
//!
//! Everything from the network is checked before use: a message that is malformed, of another
//! protocol version or run, not sealed by the instance that joined under its sender's name
//! ([`skidsim_protocol::seal`]), from an unexpected source, a duplicate, from a step already
//! consumed, beyond the run or too far ahead, or with non-finite numbers is rejected, counted by
//! reason and sender ([`crate::rejections`]); the run goes on with the valid samples. Two
//! different sealed samples of one step end the run: only their producer can have made them.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::hash::{BuildHasher, Hasher};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Serialize;
use skidsim_model::events::ScheduledEvent;
use zenoh::bytes::ZBytes;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::liveliness::{Vanished, TOKEN_GRACE};
use crate::lost_sample::LostSample;
use crate::network::NetworkOptions;
use crate::poller::{until_polled_again, Driving, Poller};
use crate::rejections::{reason_of, Rejections};
use crate::step_buffer::StepBuffer;
use skidsim_protocol::keys::{Keys, MASTER_NAME};
use skidsim_protocol::seal::{open_from, unsealed, SealKey};
use skidsim_protocol::validate::check_sample;
use skidsim_protocol::wire::{
    decode, decode_data, encode, AnySample, Data, Header, HeaderRef, JoinReply, JoinRequest, Lost,
    MasterMessage, Progress, ReadyReply, Report, RestorePoint, Role, RunConfig, Snapshot, Topic,
    WireError, PROTOCOL_VERSION,
};

/// How often hellos, and progress reports, are sent.
pub(crate) const TICK: Duration = Duration::from_millis(20);
/// How often the heartbeat is published.
const HEARTBEAT: Duration = Duration::from_millis(50);
/// Stepping in its own thread, the loop's next sample usually arrives within a round trip:
/// polling the inbox that long, giving the CPU away between tries, saves the futex sleep and
/// wake-up of a blocking receive (docs/speed.md). Past it the receive blocks, so an idle
/// participant does not spin.
const POLLS_BEFORE_BLOCKING: u32 = 100;

/// Why a participant stopped.
#[derive(Debug, thiserror::Error)]
pub enum Stop {
    #[error("the time-master ended the run")]
    Finished,
    #[error("the run was aborted: {0}")]
    Aborted(String),
    /// Its liveliness token stayed away for [`TOKEN_GRACE`].
    #[error("the time-master is gone")]
    MasterGone,
    #[error("refused at join: {0}")]
    Refused(String),
    #[error(
        "no time-master answered within {0:?} (is it running, with the same run id and endpoints?)"
    )]
    JoinTimeout(Duration),
    #[error("no message for {0:?} while waiting for {1}")]
    Stalled(Duration, String),
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The run goes back to a checkpoint: the participant's runtime has been reset to it, and
    /// its service restores its snapshot ([`Participant::take_restored`]) and goes on from there.
    #[error("the run goes back to the checkpoint of step {0}")]
    Restoring(u64),
    #[error("replaced: the run continues with another instance of `{0}`")]
    Replaced(String),
}

impl Stop {
    /// A process exit code: 0 for a normal end, 3 when refused, 1 otherwise.
    pub fn exit_code(&self) -> i32 {
        match self {
            Stop::Finished => 0,
            Stop::Refused(_) => 3,
            _ => 1,
        }
    }
}

fn zerr(e: impl std::fmt::Display) -> Stop {
    Stop::Zenoh(e.to_string())
}

/// Who a participant is and what it exchanges.
#[derive(Clone, Debug)]
pub struct ParticipantSpec {
    pub name: String,
    pub role: Role,
    pub blocking: bool,
    /// Topics it needs, each from one expected source.
    pub inputs: Vec<(Topic, String)>,
    pub outputs: Vec<Topic>,
    /// How long to wait for the time-master to answer the join.
    pub join_timeout: Duration,
    /// How long to wait for any message before giving up.
    pub stall_timeout: Duration,
}

enum Inbound {
    /// A data sample's payload, as Zenoh received it (read in place, not copied).
    Data(Topic, ZBytes),
    Master(Vec<u8>),
}

/// What the heartbeat thread reports.
#[derive(Default)]
struct Shared {
    epoch: AtomicU64,
    next_step: AtomicU64,
    request: AtomicU64,
    finished: AtomicBool,
    rejected: AtomicU64,
    digest: Mutex<Option<String>>,
    conflict: Mutex<Option<String>>,
    stop: AtomicBool,
}

impl Shared {
    fn progress(&self) -> Progress {
        let request = self.request.load(Ordering::Relaxed);
        Progress {
            next_step: self.next_step.load(Ordering::Relaxed),
            request: (request != u64::MAX).then_some(request),
            finished: self.finished.load(Ordering::Relaxed),
            rejected: self.rejected.load(Ordering::Relaxed),
            digest: self.digest.lock().map(|d| d.clone()).unwrap_or_default(),
            conflict: self.conflict.lock().map(|c| c.clone()).unwrap_or_default(),
        }
    }
}

/// How many consumed steps an input remembers, to tell a late repeat from a conflict: a
/// producer's sample of a step is sent while the run is at most a grant window past it, and
/// samples up to two windows ahead are buffered.
fn remembered(config: &RunConfig) -> usize {
    usize::try_from(config.window.max(1).saturating_mul(2)).unwrap_or(usize::MAX)
}

/// Why a sample was not buffered.
#[derive(Debug, thiserror::Error)]
enum Refusal {
    #[error("from the past, already at step {consumed}")]
    Past { consumed: u64 },
    #[error("out of range, the run has {steps} steps")]
    OutOfRange { steps: u64 },
    #[error("too far ahead, consumed up to {consumed}")]
    TooFarAhead { consumed: u64 },
    #[error("duplicate")]
    Duplicate,
    #[error("a different sample of a step already received")]
    Conflict,
    #[error("invalid values: {0}")]
    Invalid(String),
}

/// A number no other process is likely to pick: the instance id of this participant.
fn random_instance() -> u64 {
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos()),
    );
    h.write_u32(std::process::id());
    h.finish()
}

/// Called with the lost participants while the run waits for their replacements.
pub type RecoveryHook = Box<dyn FnMut(&[Lost]) + Send>;

impl Refusal {
    /// The reason's name in the rejection counts.
    fn kind(&self) -> &'static str {
        match self {
            Refusal::Past { .. } => "from the past",
            Refusal::OutOfRange { .. } => "out of range",
            Refusal::TooFarAhead { .. } => "too far ahead",
            Refusal::Duplicate => "duplicate",
            Refusal::Conflict => "conflict",
            Refusal::Invalid(_) => "invalid values",
        }
    }
}

pub struct Participant {
    session: Session,
    keys: Keys,
    spec: ParticipantSpec,
    config: RunConfig,
    inbox: Receiver<Inbound>,
    /// For subscribers declared after the join.
    inbox_tx: Sender<Inbound>,
    publishers: BTreeMap<Topic, Publisher<'static>>,
    /// Per input topic, its samples waiting from the next step to be consumed on.
    inputs: BTreeMap<Topic, StepBuffer>,
    horizon: u64,
    events: VecDeque<ScheduledEvent>,
    next_event_index: u64,
    /// The epoch this participant is in: messages of other epochs are not used.
    epoch: u64,
    instance: u64,
    /// The checkpoint the run went back to, until the service takes its snapshot.
    restored: Option<(u64, Vec<u8>)>,
    on_recovering: Option<RecoveryHook>,
    shared: Arc<Shared>,
    rejections: Rejections,
    /// This instance's key: everything it sends is sealed with it.
    seal: SealKey,
    /// The key of the time-master's messages.
    master_seal: SealKey,
    /// The keys of the instances in the run in this epoch, by name, from the readiness
    /// barrier: only samples sealed with their sender's are used.
    senders: BTreeMap<String, SealKey>,
    /// The reports the time-master sent with the end of the run.
    final_reports: Vec<Report>,
    heartbeat: Option<JoinHandle<()>>,
    _token: LivelinessToken,
    _subscribers: Vec<Subscriber<()>>,
    /// The time-master's token while it is away ([`TOKEN_GRACE`]).
    master_vanished: Arc<Mutex<Vanished<u64>>>,
    _master_watch: Subscriber<()>,
    /// Polls the steps when a message is queued ([`crate::poller`]).
    poller: Arc<Poller>,
    /// Whether the steps are polled where messages arrive, rather than waiting in this thread.
    on_arrival: bool,
    /// A test fault: a sample not sent ([`crate::lost_sample`]).
    lost_sample: Option<LostSample>,
}

impl Participant {
    /// Opens a session, joins the run and returns its configuration.
    pub fn join(
        network: &NetworkOptions,
        run: &str,
        spec: ParticipantSpec,
    ) -> Result<Participant, Stop> {
        let keys = Keys::new(run).map_err(|e| Stop::Refused(e.to_string()))?;
        let lost_sample = LostSample::from_env().map_err(Stop::Refused)?;
        let config = network
            .zenoh_config()
            .map_err(|e| Stop::Refused(e.to_string()))?;
        let session = zenoh::open(config).wait().map_err(zerr)?;
        let (tx, inbox) = channel();

        let master_vanished: Arc<Mutex<Vanished<u64>>> = Arc::default();
        let watch = master_vanished.clone();
        let master_watch = session
            .liveliness()
            .declare_subscriber(keys.alive_of(MASTER_NAME))
            .callback(move |s| {
                let Some((_, instance)) = Keys::parse_alive(s.key_expr().as_str()) else {
                    return;
                };
                let mut vanished = watch.lock().unwrap_or_else(|e| e.into_inner());
                if s.kind() == SampleKind::Delete {
                    tracing::warn!(
                        "the time-master's liveliness token vanished: it counts as gone unless \
                         it is back within {TOKEN_GRACE:?}"
                    );
                    vanished.vanished(instance, Instant::now());
                } else if let Some(away) = vanished.came_back(&instance, Instant::now()) {
                    tracing::info!("the time-master's liveliness token is back after {away:?}");
                }
            })
            .wait()
            .map_err(zerr)?;
        let poller = Arc::new(Poller::default());
        let mut subscribers = Vec::new();
        for (topic, _) in &spec.inputs {
            subscribers.push(subscribe_input(&session, &keys, *topic, &tx, &poller)?);
        }
        let (grant_tx, grant_poller) = (tx.clone(), poller.clone());
        subscribers.push(
            session
                .declare_subscriber(keys.grant())
                .callback(move |s| {
                    let _ = grant_tx.send(Inbound::Master(s.payload().to_bytes().into_owned()));
                    grant_poller.arrived();
                })
                .wait()
                .map_err(zerr)?,
        );
        let instance = random_instance();
        let token = session
            .liveliness()
            .declare_token(keys.alive(&spec.name, instance))
            .wait()
            .map_err(zerr)?;

        let header = Header {
            protocol: PROTOCOL_VERSION,
            run: run.to_string(),
            source: spec.name.clone(),
            step: 0,
            epoch: 0,
        };
        let request = encode(
            &header,
            &JoinRequest {
                role: spec.role,
                blocking: spec.blocking,
                instance,
            },
        );
        let admission = query_until_answered(
            &session,
            &keys.join(),
            &request,
            run,
            None,
            spec.join_timeout,
        )
        .and_then(|reply: JoinReply| match reply {
            JoinReply::Accepted(a) => Ok(a),
            JoinReply::Refused(why) => Err(Stop::Refused(why)),
        })?;
        let config = admission.config;
        let seal = SealKey::new(&admission.key);

        let mut publishers = BTreeMap::new();
        for topic in &spec.outputs {
            publishers.insert(*topic, declare_publisher(&session, keys.data(*topic))?);
        }
        let shared = Arc::new(Shared {
            request: AtomicU64::new(u64::MAX),
            ..Shared::default()
        });
        let heartbeat = Some(spawn_heartbeat(
            session.clone(),
            keys.progress(&spec.name),
            header.clone(),
            seal.clone(),
            shared.clone(),
        )?);
        let inputs = spec
            .inputs
            .iter()
            .map(|(t, _)| (*t, StepBuffer::new(remembered(&config))))
            .collect();
        let mut events: Vec<ScheduledEvent> = config.events.clone();
        events.sort_by_key(|e| e.step);
        let events = events.into();
        let next_event_index = config.events.len() as u64;
        let rejections = Rejections::new(&spec.name);
        Ok(Participant {
            session,
            keys,
            spec,
            config,
            inbox,
            inbox_tx: tx,
            publishers,
            inputs,
            horizon: 0,
            events,
            next_event_index,
            epoch: 0,
            instance,
            restored: None,
            on_recovering: None,
            rejections,
            shared,
            seal,
            master_seal: SealKey::new(&admission.master_key),
            senders: BTreeMap::new(),
            final_reports: Vec::new(),
            heartbeat,
            _token: token,
            _subscribers: subscribers,
            master_vanished,
            _master_watch: master_watch,
            poller,
            on_arrival: false,
            lost_sample,
        })
    }

    /// Subscribes to one more input before the barrier, for inputs the run's configuration
    /// reveals (a force federate).
    pub fn add_input(&mut self, topic: Topic, source: &str) -> Result<(), Stop> {
        let sub = subscribe_input(
            &self.session,
            &self.keys,
            topic,
            &self.inbox_tx,
            &self.poller,
        )?;
        self._subscribers.push(sub);
        self.spec.inputs.push((topic, source.to_string()));
        self.inputs
            .insert(topic, StepBuffer::new(remembered(&self.config)));
        Ok(())
    }

    /// What polls this participant's steps ([`crate::drive`]).
    pub(crate) fn poller(&self) -> Arc<Poller> {
        self.poller.clone()
    }

    /// Whether its steps wait where messages arrive or in this thread ([`Driving`]).
    pub(crate) fn set_driving(&mut self, driving: Driving) {
        self.on_arrival = driving == Driving::OnArrival;
    }

    pub fn config(&self) -> &RunConfig {
        &self.config
    }

    pub fn name(&self) -> &str {
        &self.spec.name
    }

    /// Calls `hook` with the lost participants whenever the time-master says it waits for their
    /// replacements (a supervisor restarts them).
    pub fn on_recovering(&mut self, hook: RecoveryHook) {
        self.on_recovering = Some(hook);
    }

    /// The readiness barrier: sends hellos on every output until the first grant, and tells the
    /// time-master it is ready once a hello arrived on every input and the master's barrier
    /// message arrived (so every route this participant depends on exists). After a restore
    /// (or one that arrives meanwhile) it is passed again in the new epoch, where the master's
    /// repeated restore message stands for its barrier message.
    pub fn barrier(&mut self) -> Result<(), Stop> {
        let mut heard: BTreeSet<Topic> = BTreeSet::new();
        let mut heard_master = false;
        let mut reported = false;
        let mut deadline = Instant::now() + self.spec.join_timeout;
        loop {
            let hello_header = self.header(0);
            let hello = self.seal.seal(encode(hello_header, &Data::<()>::Hello));
            for p in self.publishers.values() {
                p.put(hello.clone()).wait().map_err(zerr)?;
            }
            let tick_end = Instant::now() + TICK;
            while let Some(msg) = self.next_inbound_blocking(tick_end)? {
                match msg {
                    Inbound::Data(topic, bytes) => {
                        if let Some(topic) = self.accept_data(topic, &bytes.to_bytes())? {
                            heard.insert(topic);
                        }
                    }
                    Inbound::Master(bytes) => match self.accept_master(&bytes) {
                        Ok(Some(MasterMessage::Barrier | MasterMessage::Restore(_))) => {
                            heard_master = true
                        }
                        Ok(Some(MasterMessage::Grant { .. })) => return Ok(()),
                        Ok(_) => {}
                        Err(Stop::Restoring(_)) => {
                            // A new epoch: everything heard so far was of the old one.
                            heard.clear();
                            heard_master = true;
                            reported = false;
                            deadline = Instant::now() + self.spec.join_timeout;
                        }
                        Err(stop) => return Err(stop),
                    },
                }
            }
            let all_inputs = self.spec.inputs.iter().all(|(t, _)| heard.contains(t));
            if all_inputs && heard_master && !reported {
                let msg = self.seal.seal(encode(self.header(0), &()));
                let ack: ReadyReply = query_until_answered(
                    &self.session,
                    &self.keys.ready(),
                    &msg,
                    self.keys.run(),
                    Some(&self.master_seal),
                    self.spec.join_timeout,
                )?;
                match ack {
                    ReadyReply::Ready(keys) => {
                        self.senders = keys
                            .iter()
                            .map(|k| (k.name.clone(), SealKey::new(&k.key)))
                            .collect();
                        reported = true;
                    }
                    // Someone has yet to join, or the master has left this epoch (its restore
                    // is on the way): report again.
                    ReadyReply::NotYet(why) => {
                        tracing::debug!(participant = %self.spec.name, "{why}")
                    }
                    ReadyReply::Refused(why) => return Err(Stop::Refused(why)),
                }
            }
            if Instant::now() > deadline {
                let missing: Vec<&str> = self
                    .spec
                    .inputs
                    .iter()
                    .filter(|(t, _)| !heard.contains(t))
                    .map(|(t, _)| t.name())
                    .collect();
                return Err(Stop::Stalled(self.spec.join_timeout, format!("the readiness barrier (inputs not heard: {missing:?}, master heard: {heard_master})")));
            }
        }
    }

    /// The checkpoint the run went back to and this participant's snapshot of it, once.
    pub fn take_restored(&mut self) -> Option<(u64, Vec<u8>)> {
        self.restored.take()
    }

    /// Sends this participant's snapshot at checkpoint step k to the time-master's store.
    pub fn checkpoint(&self, k: u64, state: Vec<u8>) -> Result<(), Stop> {
        self.session
            .put(
                self.keys.checkpoint(&self.spec.name),
                self.seal.seal(encode(self.header(k), &Snapshot { state })),
            )
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zerr)
    }

    fn header(&self, step: u64) -> HeaderRef<'_> {
        HeaderRef {
            protocol: PROTOCOL_VERSION,
            run: self.keys.run(),
            source: &self.spec.name,
            step,
            epoch: self.epoch,
        }
    }

    fn check_master(&self) -> Result<(), Stop> {
        let mut vanished = self
            .master_vanished
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if vanished.gone(Instant::now()).is_empty() {
            Ok(())
        } else {
            Err(Stop::MasterGone)
        }
    }

    /// The next inbound message, waited for in this thread until `deadline` (the barrier, and
    /// steps driven [`Driving::OnThread`]).
    fn next_inbound_blocking(&self, deadline: Instant) -> Result<Option<Inbound>, Stop> {
        self.check_master()?;
        for _ in 0..POLLS_BEFORE_BLOCKING {
            match self.inbox.try_recv() {
                Ok(m) => return Ok(Some(m)),
                Err(TryRecvError::Empty) => std::thread::yield_now(),
                Err(TryRecvError::Disconnected) => break,
            }
        }
        match self
            .inbox
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            Ok(m) => Ok(Some(m)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(Stop::Zenoh("session closed".into())),
        }
    }

    /// The next inbound message, or `None` once `deadline` has passed. Polled on arrival, the
    /// steps give their thread back while none is queued, to be polled again on the next
    /// arrival or tick; driven on their own thread, they wait in it.
    async fn next_inbound(&mut self, deadline: Instant) -> Result<Option<Inbound>, Stop> {
        if !self.on_arrival {
            return self.next_inbound_blocking(deadline);
        }
        loop {
            self.check_master()?;
            match self.inbox.try_recv() {
                Ok(m) => return Ok(Some(m)),
                Err(TryRecvError::Disconnected) => {
                    return Err(Stop::Zenoh("session closed".into()))
                }
                Err(TryRecvError::Empty) if Instant::now() >= deadline => return Ok(None),
                Err(TryRecvError::Empty) => until_polled_again().await,
            }
        }
    }

    fn reject(&mut self, reason: &'static str, sender: &str, detail: impl FnOnce() -> String) {
        self.rejections.add(reason, sender, detail);
        self.shared.rejected.fetch_add(1, Ordering::Relaxed);
    }

    /// Checks a data message's seal with its sender's key, or, before the barrier told the
    /// keys, lets only a hello through unchecked (it carries nothing but its route).
    fn open_data<'a>(&self, topic: Topic, frame: &'a [u8]) -> Result<&'a [u8], WireError> {
        if !self.senders.is_empty() {
            return open_from(frame, self.keys.run(), |name| {
                self.senders.get(name).cloned()
            });
        }
        let message = unsealed(frame)?;
        match decode_data(topic, message, self.keys.run())? {
            (_, None) => Ok(message),
            (header, Some(_)) => Err(WireError::UnknownSender(header.source.to_string())),
        }
    }

    /// Checks a data message and buffers its sample; returns the topic for a valid hello. Two
    /// different samples of one step from its sender end the run.
    fn accept_data(&mut self, topic: Topic, frame: &[u8]) -> Result<Option<Topic>, Stop> {
        let decoded = self
            .open_data(topic, frame)
            .and_then(|message| decode_data(topic, message, self.keys.run()));
        let (header, samples) = match decoded {
            Ok(v) => v,
            Err(e) => {
                let reason = reason_of(&e);
                let sender = unsealed(frame)
                    .and_then(|m| decode_data(topic, m, self.keys.run()))
                    .map_or_else(|_| "?".to_string(), |(h, _)| h.source.to_string());
                self.reject(reason, &sender, || format!("on {}: {e}", topic.name()));
                return Ok(None);
            }
        };
        if header.epoch != self.epoch {
            // Sent before a restore (or by a replaced instance): computed again in this epoch.
            let epoch = self.epoch;
            self.reject("other epoch", header.source, || {
                format!(
                    "epoch {} on {} from `{}`, this participant is in epoch {epoch}",
                    header.epoch,
                    topic.name(),
                    header.source,
                )
            });
            return Ok(None);
        }
        let expected = self
            .spec
            .inputs
            .iter()
            .find(|(t, _)| *t == topic)
            .map(|(_, s)| s.as_str());
        if expected != Some(header.source) {
            self.reject("unexpected source", header.source, || {
                format!("`{}` on {}", header.source, topic.name())
            });
            return Ok(None);
        }
        let Some(samples) = samples else {
            return Ok(Some(topic));
        };
        for (i, sample) in samples.into_iter().enumerate() {
            let k = header.step.saturating_add(i as u64);
            match self.check_step(topic, k, &sample) {
                Err(Refusal::Conflict) => {
                    let conflict = format!(
                        "two different samples of step {k} on {} in epoch {}, both sealed with \
                         the key of `{}`, the instance that joined under that name: its \
                         computation is not deterministic, or its key is known to another \
                         process",
                        topic.name(),
                        header.epoch,
                        header.source
                    );
                    return Err(self.report_conflict(conflict));
                }
                Err(reason) => {
                    self.reject(reason.kind(), header.source, || {
                        format!(
                            "step {k} on {} from `{}`: {reason}",
                            topic.name(),
                            header.source
                        )
                    });
                }
                Ok(()) => {
                    if let Some(buffer) = self.inputs.get_mut(&topic) {
                        buffer.insert(k, sample);
                    }
                }
            }
        }
        Ok(None)
    }

    /// Tells the time-master, which fails the run, and stops: a result from these inputs cannot
    /// be trusted.
    fn report_conflict(&mut self, conflict: String) -> Stop {
        tracing::error!(participant = %self.spec.name, "{conflict}");
        *self
            .shared
            .conflict
            .lock()
            .unwrap_or_else(|e| e.into_inner()) = Some(conflict.clone());
        let report = self
            .seal
            .seal(encode(self.header(0), &self.shared.progress()));
        let _ = self
            .session
            .put(self.keys.progress(&self.spec.name), report)
            .congestion_control(CongestionControl::Block)
            .priority(Priority::RealTime)
            .wait();
        Stop::Aborted(conflict)
    }

    /// Whether a sample of step k on `topic` may be buffered.
    fn check_step(&mut self, topic: Topic, k: u64, sample: &AnySample) -> Result<(), Refusal> {
        let mut buffer = self.inputs.get_mut(&topic);
        let consumed = buffer.as_ref().map_or(0, |b| b.next());
        if k < consumed {
            if let Some(true) = buffer.and_then(|b| b.differs_from_consumed(k, sample)) {
                return Err(Refusal::Conflict);
            }
            return Err(Refusal::Past { consumed });
        }
        if k >= self.config.steps {
            return Err(Refusal::OutOfRange {
                steps: self.config.steps,
            });
        }
        if k >= consumed.saturating_add(2 * self.config.window.max(1)) {
            return Err(Refusal::TooFarAhead { consumed });
        }
        match buffer.as_mut().and_then(|b| b.get(k)) {
            Some(first) if *first == *sample => return Err(Refusal::Duplicate),
            Some(_) => return Err(Refusal::Conflict),
            None => {}
        }
        check_sample(sample).map_err(Refusal::Invalid)
    }

    /// Decodes a master message and applies a grant or a restore.
    fn accept_master(&mut self, frame: &[u8]) -> Result<Option<MasterMessage>, Stop> {
        let decoded = self
            .master_seal
            .open(frame)
            .and_then(|message| decode::<MasterMessage>(message, self.keys.run()));
        let (epoch, msg) = match decoded {
            Ok((h, m)) if h.source == MASTER_NAME => (h.epoch, m),
            Ok((h, _)) => {
                self.reject("unexpected source", &h.source, || {
                    format!("`{}` on the grant key", h.source)
                });
                return Ok(None);
            }
            Err(e) => {
                // An unknown sender cannot happen here: the master's key is the only one tried.
                self.reject(reason_of(&e), MASTER_NAME, || {
                    format!("on the grant key: {e}")
                });
                return Ok(None);
            }
        };
        match &msg {
            MasterMessage::Grant {
                horizon,
                first_event,
                events,
            } => {
                if epoch < self.epoch {
                    // Sent before the restore this participant already made.
                    return Ok(None);
                }
                if epoch > self.epoch {
                    return Err(Stop::Aborted(format!(
                        "a grant of epoch {epoch} reached `{}` in epoch {}: a restore was missed",
                        self.spec.name, self.epoch
                    )));
                }
                if *first_event != self.next_event_index {
                    return Err(Stop::Aborted(format!(
                        "event log out of order: expected event {}, the grant starts at {first_event}",
                        self.next_event_index
                    )));
                }
                self.next_event_index += events.len() as u64;
                // Injected events may land before events of the scenario already waiting: keep
                // the queue in step order, and in log order within a step (a stable sort), as
                // the in-process runner orders a replayed log.
                self.events.extend(events.iter().copied());
                self.events.make_contiguous().sort_by_key(|e| e.step);
                self.horizon = self.horizon.max(*horizon);
            }
            MasterMessage::Finished(reports) => {
                self.final_reports = reports.clone();
                return Err(Stop::Finished);
            }
            MasterMessage::Abort(why) => return Err(Stop::Aborted(why.clone())),
            MasterMessage::Recovering(lost) => {
                if let Some(hook) = self.on_recovering.as_mut() {
                    hook(lost);
                }
            }
            MasterMessage::Restore(point) if point.epoch > self.epoch => {
                self.restore(point)?;
                return Err(Stop::Restoring(point.step));
            }
            MasterMessage::Restore(_) | MasterMessage::Barrier => {}
        }
        Ok(Some(msg))
    }

    /// Resets the runtime to a checkpoint in the restore's epoch: nothing buffered is kept (it
    /// is sent again), inputs are consumed up to the checkpoint, and the events from its step
    /// on are due again.
    fn restore(&mut self, point: &RestorePoint) -> Result<(), Stop> {
        if point.instance_of(&self.spec.name) != Some(self.instance) {
            return Err(Stop::Replaced(self.spec.name.clone()));
        }
        let k = point.step;
        tracing::info!(participant = %self.spec.name, "restoring the checkpoint of step {k} (epoch {})", point.epoch);
        self.epoch = point.epoch;
        // The instances of the new epoch (a replacement has a key of its own) are told at its
        // barrier.
        self.senders.clear();
        self.shared.epoch.store(point.epoch, Ordering::Relaxed);
        self.shared.next_step.store(k, Ordering::Relaxed);
        self.shared.request.store(u64::MAX, Ordering::Relaxed);
        self.shared.finished.store(false, Ordering::Relaxed);
        for buffer in self.inputs.values_mut() {
            buffer.reset(k);
        }
        self.horizon = k;
        let mut events: Vec<ScheduledEvent> = point
            .events
            .iter()
            .filter(|e| e.step >= k)
            .copied()
            .collect();
        events.sort_by_key(|e| e.step);
        self.events = events.into();
        self.next_event_index = point.events.len() as u64;
        let snapshot = point.snapshot_of(&self.spec.name).ok_or_else(|| {
            Stop::Aborted(format!(
                "the checkpoint of step {k} has no snapshot of `{}`",
                self.spec.name
            ))
        })?;
        self.restored = Some((k, snapshot.to_vec()));
        Ok(())
    }

    /// Handles one inbound message or times out at `deadline`.
    async fn pump(&mut self, deadline: Instant) -> Result<bool, Stop> {
        match self.next_inbound(deadline).await? {
            Some(Inbound::Data(topic, bytes)) => {
                self.accept_data(topic, &bytes.to_bytes())?;
                Ok(true)
            }
            Some(Inbound::Master(bytes)) => self.accept_master(&bytes).map(|_| true),
            None => Ok(false),
        }
    }

    async fn wait_for(
        &mut self,
        what: impl Fn(&Participant) -> bool,
        describe: impl Fn() -> String,
    ) -> Result<(), Stop> {
        if what(self) {
            return Ok(());
        }
        let mut last_message = Instant::now();
        while !what(self) {
            if self.pump(Instant::now() + TICK).await? {
                last_message = Instant::now();
            } else if last_message.elapsed() > self.spec.stall_timeout {
                return Err(Stop::Stalled(self.spec.stall_timeout, describe()));
            }
        }
        Ok(())
    }

    /// Waits until step k is granted, records that the participant is at k, and returns the
    /// events that apply from step k on (those scheduled at k or before, not yet returned).
    pub async fn begin_step(&mut self, k: u64) -> Result<Vec<ScheduledEvent>, Stop> {
        self.shared.next_step.store(k, Ordering::Relaxed);
        self.wait_for(|p| k < p.horizon, || format!("a grant for step {k}"))
            .await?;
        let mut due = Vec::new();
        while let Some(e) = self.events.front().filter(|e| e.step <= k) {
            due.push(*e);
            self.events.pop_front();
        }
        Ok(due)
    }

    /// Steps below the current grant's horizon may be computed.
    pub fn horizon(&self) -> u64 {
        self.horizon
    }

    /// Waits until the sample of `topic` for step k has arrived, and takes it.
    pub async fn receive(&mut self, topic: Topic, k: u64) -> Result<AnySample, Stop> {
        self.wait_for(
            |p| p.inputs.get(&topic).is_some_and(|b| b.contains(k)),
            || format!("{} of step {k}", topic.name()),
        )
        .await?;
        Ok(self.try_take(topic, k).expect("the sample has arrived"))
    }

    /// Takes the sample of `topic` for step k if it has arrived, without waiting.
    pub fn try_take(&mut self, topic: Topic, k: u64) -> Option<AnySample> {
        self.inputs.get_mut(&topic)?.take(k)
    }

    /// Publishes the sample of step k on one of this participant's output topics.
    pub fn publish<T: Serialize>(&self, topic: Topic, k: u64, sample: &T) -> Result<(), Stop> {
        if self
            .lost_sample
            .as_ref()
            .is_some_and(|l| l.loses(topic, k, self.epoch))
        {
            tracing::warn!(
                "{}: test fault: the {} sample of step {k} is not sent",
                self.spec.name,
                topic.name()
            );
            return Ok(());
        }
        let publisher = self
            .publishers
            .get(&topic)
            .expect("publish only on declared outputs");
        publisher
            .put(
                self.seal
                    .seal(encode(self.header(k), &Data::Sample(sample))),
            )
            .wait()
            .map_err(zerr)
    }

    /// Publishes the samples of steps `first`, `first + 1`, … in one message.
    pub fn publish_batch<T: Serialize>(
        &self,
        topic: Topic,
        first: u64,
        samples: &[T],
    ) -> Result<(), Stop> {
        if samples.is_empty() {
            return Ok(());
        }
        let publisher = self
            .publishers
            .get(&topic)
            .expect("publish only on declared outputs");
        let data: Data<&T> = Data::Batch(samples.iter().collect());
        publisher
            .put(self.seal.seal(encode(self.header(first), &data)))
            .wait()
            .map_err(zerr)
    }

    /// Reports the end of its work (with a digest, for the recorder) and waits for the master to
    /// end the run; returns every participant's final report. A restore may still come (another
    /// participant was lost before it finished): then [`Stop::Restoring`].
    pub async fn finish(
        &mut self,
        steps_done: u64,
        digest: Option<String>,
    ) -> Result<Vec<Report>, Stop> {
        self.shared.next_step.store(steps_done, Ordering::Relaxed);
        *self.shared.digest.lock().expect("digest lock") = digest;
        self.shared.finished.store(true, Ordering::Relaxed);
        self.rejections.summarise(true);
        let report = self
            .seal
            .seal(encode(self.header(steps_done), &self.shared.progress()));
        self.session
            .put(self.keys.progress(&self.spec.name), report)
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zerr)?;
        loop {
            match self.pump(Instant::now() + TICK).await {
                Ok(_) => continue,
                Err(Stop::Finished) => return Ok(std::mem::take(&mut self.final_reports)),
                Err(other) => return Err(other),
            }
        }
    }

    /// Stops the heartbeat and closes the session (also done on drop).
    fn close(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.heartbeat.take() {
            let _ = h.join();
        }
        let _ = self.session.close().wait();
    }
}

impl Drop for Participant {
    fn drop(&mut self) {
        self.close();
    }
}

/// Subscribes to an input topic: each sample is queued for the participant, whose steps are
/// then polled ([`Poller::arrived`]).
fn subscribe_input(
    session: &Session,
    keys: &Keys,
    topic: Topic,
    inbox: &Sender<Inbound>,
    poller: &Arc<Poller>,
) -> Result<Subscriber<()>, Stop> {
    let (inbox, poller) = (inbox.clone(), poller.clone());
    session
        .declare_subscriber(keys.data(topic))
        .callback(move |s| {
            let _ = inbox.send(Inbound::Data(topic, s.payload().clone()));
            poller.arrived();
        })
        .wait()
        .map_err(zerr)
}

fn declare_publisher(session: &Session, key: String) -> Result<Publisher<'static>, Stop> {
    session
        .declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(zerr)
}

/// Publishes the participant's progress every [`HEARTBEAT`] until told to stop. A heartbeat
/// that finds its queue full is dropped, not waited for: the next one says the same, and a
/// heartbeat thread blocked behind data would look like a hung participant. It goes out at
/// Zenoh's highest priority, whose queue on every link is sent before the data's, so samples
/// held up by a slow reader or a flood do not hold it up.
fn spawn_heartbeat(
    session: Session,
    key: String,
    header: Header,
    seal: SealKey,
    shared: Arc<Shared>,
) -> Result<JoinHandle<()>, Stop> {
    let publisher = session
        .declare_publisher(key)
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::RealTime)
        .express(true)
        .wait()
        .map_err(zerr)?;
    std::thread::Builder::new()
        .name("heartbeat".into())
        .spawn(move || {
            while !shared.stop.load(Ordering::Relaxed) {
                let progress = shared.progress();
                let header = Header {
                    step: progress.next_step,
                    epoch: shared.epoch.load(Ordering::Relaxed),
                    ..header.clone()
                };
                let message = seal.seal(encode(&header, &progress));
                if publisher.put(message).wait().is_err() {
                    break;
                }
                std::thread::sleep(HEARTBEAT);
            }
        })
        .map_err(zerr)
}

/// Sends a query until some queryable answers (routes appear only after discovery), decoding
/// the reply body, opened with `sealed_by` where the reply is sealed; gives up after `timeout`.
pub fn query_until_answered<R: serde::de::DeserializeOwned + Serialize>(
    session: &Session,
    key: &str,
    payload: &[u8],
    run: &str,
    sealed_by: Option<&SealKey>,
    timeout: Duration,
) -> Result<R, Stop> {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        let replies = session
            .get(key)
            .payload(payload.to_vec())
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(zerr)?;
        if let Ok(reply) = replies.recv() {
            match reply.result() {
                Ok(sample) => {
                    let bytes = sample.payload().to_bytes();
                    let message = match sealed_by {
                        Some(seal) => seal.open(&bytes),
                        None => Ok(&bytes[..]),
                    };
                    return message
                        .and_then(|m| decode::<R>(m, run))
                        .map(|(_, r)| r)
                        .map_err(|e| Stop::Zenoh(format!("reply on {key}: {e}")));
                }
                // No service replies with an error: this one is Zenoh's own (its query timed out,
                // e.g. while routes are still forming at the start of a busy run), so ask again.
                Err(e) => tracing::debug!(
                    "no answer on {key} yet: {}",
                    String::from_utf8_lossy(&e.payload().to_bytes())
                ),
            }
        }
        std::thread::sleep(TICK);
    }
    Err(Stop::JoinTimeout(timeout))
}
