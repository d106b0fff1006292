//! The participant runtime: the Zenoh shell of the protocol's participant core
//! ([`skidsim_protocol::participant`], where every rule of the protocol is). It joins a run,
//! passes the readiness barrier, hands its service the inputs of step k exactly when all of
//! them are there, publishes its outputs for k, reports progress (which is also its heartbeat),
//! and stops when the time-master says so.
//!
//! Everything from the network is checked by the core before use: a message that is malformed,
//! of another protocol version or run, not sealed by the instance that joined under its
//! sender's name ([`skidsim_protocol::seal`]), from an unexpected source, a duplicate, from a
//! step already consumed, beyond the run or too far ahead, or with non-finite numbers is
//! rejected, counted by reason and sender and logged here ([`crate::rejections`]); the run goes
//! on with the valid samples. Two different sealed samples of one step end the run: only their
//! producer can have made them.

use std::collections::BTreeMap;
use std::hash::{BuildHasher, Hasher};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Serialize;
use skidsim_protocol::events::ScheduledEvent;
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
use crate::rejections::RejectionLog;
use skidsim_protocol::keys::{Keys, MASTER_NAME};
use skidsim_protocol::participant::{join_request, CoreStop, ParticipantCore, Sealer};
use skidsim_protocol::wire::{
    decode, AnySample, JoinReply, Lost, MasterMessage, Progress, ReadyReply, Report, Role,
    RunConfig, Topic,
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

/// What the heartbeat thread reports: the core's progress, copied after every change.
#[derive(Default)]
struct Shared {
    epoch: AtomicU64,
    progress: Mutex<Option<Progress>>,
    stop: AtomicBool,
}

impl Shared {
    fn progress(&self) -> Option<Progress> {
        self.progress.lock().map(|p| p.clone()).unwrap_or_default()
    }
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

impl From<CoreStop> for Stop {
    fn from(stop: CoreStop) -> Stop {
        match stop {
            CoreStop::Finished => Stop::Finished,
            CoreStop::Aborted(why) | CoreStop::Conflict(why) => Stop::Aborted(why),
            CoreStop::Refused(why) => Stop::Refused(why),
            CoreStop::Restoring(k) => Stop::Restoring(k),
            CoreStop::Replaced(name) => Stop::Replaced(name),
        }
    }
}

/// The Zenoh shell of a participant: the protocol is its [`ParticipantCore`]'s; here are the
/// session, its subscribers feeding an inbox, the publishers, the heartbeat thread and the
/// waits.
pub struct Participant {
    session: Session,
    keys: Keys,
    spec: ParticipantSpec,
    core: ParticipantCore,
    inbox: Receiver<Inbound>,
    /// For subscribers declared after the join.
    inbox_tx: Sender<Inbound>,
    publishers: BTreeMap<Topic, Publisher<'static>>,
    on_recovering: Option<RecoveryHook>,
    shared: Arc<Shared>,
    rejection_log: RejectionLog,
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

        let request = join_request(run, &spec.name, spec.role, spec.blocking, instance);
        let frame = query_until_answered(&session, &keys.join(), &request, spec.join_timeout)?;
        let (_, reply) = decode::<JoinReply>(&frame, run)
            .map_err(|e| Stop::Zenoh(format!("reply on {}: {e}", keys.join())))?;
        let core = ParticipantCore::accept(run, &spec.name, instance, spec.inputs.clone(), reply)?;

        let mut publishers = BTreeMap::new();
        for topic in &spec.outputs {
            publishers.insert(*topic, declare_publisher(&session, keys.data(*topic))?);
        }
        let shared = Arc::new(Shared::default());
        *shared.progress.lock().unwrap_or_else(|e| e.into_inner()) = Some(core.progress().clone());
        let heartbeat = Some(spawn_heartbeat(
            session.clone(),
            keys.progress(&spec.name),
            core.sealer().clone(),
            shared.clone(),
        )?);
        let rejection_log = RejectionLog::new(&spec.name);
        Ok(Participant {
            session,
            keys,
            spec,
            core,
            inbox,
            inbox_tx: tx,
            publishers,
            on_recovering: None,
            rejection_log,
            shared,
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
        self.core.add_input(topic, source);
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
        self.core.config()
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
        let mut deadline = Instant::now() + self.spec.join_timeout;
        loop {
            let hello = self.core.hello();
            for p in self.publishers.values() {
                p.put(hello.clone()).wait().map_err(zerr)?;
            }
            let tick_end = Instant::now() + TICK;
            while let Some(msg) = self.next_inbound_blocking(tick_end)? {
                match self.handle(msg) {
                    Ok(()) if self.core.barrier_passed() => return Ok(()),
                    Ok(()) => {}
                    // A new epoch: what was heard so far was of the old one.
                    Err(Stop::Restoring(_)) => deadline = Instant::now() + self.spec.join_timeout,
                    Err(stop) => return Err(stop),
                }
            }
            if self.core.ready_to_report() {
                let report = self.core.ready_report();
                let frame = query_until_answered(
                    &self.session,
                    &self.keys.ready(),
                    &report,
                    self.spec.join_timeout,
                )?;
                let reply = self
                    .core
                    .open_ready_reply(&frame)
                    .map_err(|e| Stop::Zenoh(format!("reply on {}: {e}", self.keys.ready())))?;
                if let ReadyReply::NotYet(why) = &reply {
                    // Someone has yet to join, or the master has left this epoch (its restore
                    // is on the way): report again.
                    tracing::debug!(participant = %self.spec.name, "{why}");
                }
                let result = self.core.on_ready_reply(reply);
                self.after_core(result)?;
            }
            if Instant::now() > deadline {
                return Err(Stop::Stalled(
                    self.spec.join_timeout,
                    format!(
                        "the readiness barrier (inputs not heard: {:?}, master heard: {})",
                        self.core.inputs_not_heard(),
                        self.core.heard_master()
                    ),
                ));
            }
        }
    }

    /// The checkpoint the run went back to and this participant's snapshot of it, once.
    pub fn take_restored(&mut self) -> Option<(u64, Vec<u8>)> {
        self.core.take_restored()
    }

    /// Sends this participant's snapshot at checkpoint step k to the time-master's store.
    pub fn checkpoint(&self, k: u64, state: Vec<u8>) -> Result<(), Stop> {
        self.session
            .put(
                self.keys.checkpoint(&self.spec.name),
                self.core.snapshot_frame(k, state),
            )
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zerr)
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

    /// Hands one inbound message to the core.
    fn handle(&mut self, msg: Inbound) -> Result<(), Stop> {
        let result = match msg {
            Inbound::Data(topic, bytes) => self.core.on_data(topic, &bytes.to_bytes()).map(drop),
            Inbound::Master(bytes) => match self.core.on_master(&bytes) {
                Ok(Some(MasterMessage::Recovering(lost))) => {
                    if let Some(hook) = self.on_recovering.as_mut() {
                        hook(&lost);
                    }
                    Ok(())
                }
                Ok(_) => Ok(()),
                Err(CoreStop::Restoring(k)) => {
                    let epoch = self.core.epoch();
                    tracing::info!(participant = %self.spec.name, "restoring the checkpoint of step {k} (epoch {epoch})");
                    Err(CoreStop::Restoring(k))
                }
                Err(stop) => Err(stop),
            },
        };
        self.after_core(result)
    }

    /// What follows a call into the core: its rejections logged, its progress handed to the
    /// heartbeat, a conflict reported to the time-master at once.
    fn after_core<T>(&mut self, result: Result<T, CoreStop>) -> Result<T, Stop> {
        for (r, seen) in self.core.take_rejections() {
            let detail = r.detail;
            self.rejection_log
                .note(r.reason, seen, || detail, self.core.rejections());
        }
        self.publish_progress_to_heartbeat();
        match result {
            Ok(v) => Ok(v),
            Err(CoreStop::Conflict(conflict)) => {
                tracing::error!(participant = %self.spec.name, "{conflict}");
                // The time-master fails the run: a result from these inputs cannot be trusted.
                let _ = self
                    .session
                    .put(
                        self.keys.progress(&self.spec.name),
                        self.core.progress_frame(),
                    )
                    .congestion_control(CongestionControl::Block)
                    .priority(Priority::RealTime)
                    .wait();
                Err(Stop::Aborted(conflict))
            }
            Err(stop) => Err(stop.into()),
        }
    }

    fn publish_progress_to_heartbeat(&self) {
        let progress = self.core.progress();
        let mut shared = self
            .shared
            .progress
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if shared.as_ref() != Some(progress) {
            *shared = Some(progress.clone());
        }
        self.shared
            .epoch
            .store(self.core.epoch(), Ordering::Relaxed);
    }

    /// Handles one inbound message or times out at `deadline`.
    async fn pump(&mut self, deadline: Instant) -> Result<bool, Stop> {
        match self.next_inbound(deadline).await? {
            Some(msg) => self.handle(msg).map(|()| true),
            None => Ok(false),
        }
    }

    async fn wait_for(
        &mut self,
        what: impl Fn(&ParticipantCore) -> bool,
        describe: impl Fn() -> String,
    ) -> Result<(), Stop> {
        let mut last_message = Instant::now();
        while !what(&self.core) {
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
        self.core.set_next_step(k);
        self.publish_progress_to_heartbeat();
        self.wait_for(|c| k < c.horizon(), || format!("a grant for step {k}"))
            .await?;
        Ok(self.core.due_events(k))
    }

    /// Steps below the current grant's horizon may be computed.
    pub fn horizon(&self) -> u64 {
        self.core.horizon()
    }

    /// Waits until the sample of `topic` for step k has arrived, and takes it.
    pub async fn receive(&mut self, topic: Topic, k: u64) -> Result<AnySample, Stop> {
        self.wait_for(
            |c| c.has(topic, k),
            || format!("{} of step {k}", topic.name()),
        )
        .await?;
        Ok(self.try_take(topic, k).expect("the sample has arrived"))
    }

    /// Takes the sample of `topic` for step k if it has arrived, without waiting.
    pub fn try_take(&mut self, topic: Topic, k: u64) -> Option<AnySample> {
        self.core.take(topic, k)
    }

    fn publisher(&self, topic: Topic) -> &Publisher<'static> {
        self.publishers
            .get(&topic)
            .expect("publish only on declared outputs")
    }

    /// Publishes the sample of step k on one of this participant's output topics.
    pub fn publish<T: Serialize>(&self, topic: Topic, k: u64, sample: &T) -> Result<(), Stop> {
        if self
            .lost_sample
            .as_ref()
            .is_some_and(|l| l.loses(topic, k, self.core.epoch()))
        {
            tracing::warn!(
                "{}: test fault: the {} sample of step {k} is not sent",
                self.spec.name,
                topic.name()
            );
            return Ok(());
        }
        self.publisher(topic)
            .put(self.core.sample_frame(k, sample))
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
        self.publisher(topic)
            .put(self.core.batch_frame(first, samples))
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
        self.core.finish(steps_done, digest);
        self.publish_progress_to_heartbeat();
        self.rejection_log.summarise(true, self.core.rejections());
        self.session
            .put(
                self.keys.progress(&self.spec.name),
                self.core.progress_frame(),
            )
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zerr)?;
        loop {
            match self.pump(Instant::now() + TICK).await {
                Ok(_) => continue,
                Err(Stop::Finished) => return Ok(self.core.take_final_reports()),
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
    sealer: Sealer,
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
                if let Some(progress) = shared.progress() {
                    let epoch = shared.epoch.load(Ordering::Relaxed);
                    if publisher
                        .put(sealer.progress_frame(&progress, epoch))
                        .wait()
                        .is_err()
                    {
                        break;
                    }
                }
                std::thread::sleep(HEARTBEAT);
            }
        })
        .map_err(zerr)
}

/// Sends a query until some queryable answers (routes appear only after discovery) and returns
/// the reply's payload; gives up after `timeout`.
pub fn query_until_answered(
    session: &Session,
    key: &str,
    payload: &[u8],
    timeout: Duration,
) -> Result<Vec<u8>, Stop> {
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
                Ok(sample) => return Ok(sample.payload().to_bytes().into_owned()),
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
