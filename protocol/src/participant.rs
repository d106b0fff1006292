//! A participant's side of the lockstep, without I/O (docs/protocol.md, "Participants"): frames
//! and calls in, verdicts and frames out, in the manner of sans-I/O protocol libraries. The Zenoh
//! runtime of the Rust services (`skidsim-lockstep`) and the Python federate (through the
//! native module) are shells around it, so that every rule is written once:
//!
//! - the join and the readiness barrier: hellos heard on every input and the time-master's
//!   barrier message, then one readiness report per epoch, whose reply tells the keys of the
//!   instances in the run;
//! - grants and their events, epochs and restores (a restore naming another instance of this
//!   name means it was replaced);
//! - the input window by step: a sample is checked (seal of its sender, epoch, expected source,
//!   step within the run and the window, finite values) and buffered, or rejected and counted
//!   by reason and sender; a repeat is a duplicate, a different sample of a step buffered or
//!   consumed is a conflict that ends the run;
//! - what the participant sends: hellos, samples, batches, snapshots, readiness and progress,
//!   each sealed with its key, in its epoch.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use serde::Serialize;
use skidsim_model::events::ScheduledEvent;

use crate::keys::MASTER_NAME;
use crate::rejections::{reason_of, Rejection, RejectionCounts};
use crate::seal::{open_from, unsealed, SealKey};
use crate::step_buffer::StepBuffer;
use crate::validate::check_sample;
use crate::wire::{
    decode, decode_data, encode, AnySample, Data, HeaderRef, JoinReply, JoinRequest, Lost,
    MasterMessage, Progress, ReadyReply, Report, RestorePoint, Role, RunConfig, Snapshot, Topic,
    WireError, PROTOCOL_VERSION,
};

/// Why the participant's part of the run is over, or interrupted.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CoreStop {
    #[error("the time-master ended the run")]
    Finished,
    #[error("the run was aborted: {0}")]
    Aborted(String),
    #[error("refused: {0}")]
    Refused(String),
    /// The run goes back to the checkpoint of this step, in a new epoch: the core is reset to
    /// it; the participant's own state is restored from [`ParticipantCore::take_restored`].
    #[error("the run goes back to the checkpoint of step {0}")]
    Restoring(u64),
    #[error("replaced: the run continues with another instance of `{0}`")]
    Replaced(String),
    /// Two different sealed samples of one step: the progress report that tells the
    /// time-master ([`ParticipantCore::progress_frame`]) is to be sent before stopping.
    #[error("{0}")]
    Conflict(String),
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

/// Data frames held while a readiness report waits for the keys its reply brings, at most: the
/// producers' first samples may arrive before that reply.
const HELD_FRAMES: usize = 4096;

/// The body of a join request, to send unsealed on the join key (this instance has no key yet).
pub fn join_request(run: &str, name: &str, role: Role, blocking: bool, instance: u64) -> Vec<u8> {
    let header = HeaderRef {
        protocol: PROTOCOL_VERSION,
        run,
        source: name,
        step: 0,
        epoch: 0,
    };
    encode(
        header,
        &JoinRequest {
            role,
            blocking,
            instance,
        },
    )
}

/// What seals a participant's messages: its run, name and key. The core holds one; a shell's
/// heartbeat thread holds a copy for the progress reports it sends on its own.
#[derive(Clone, Debug)]
pub struct Sealer {
    run: String,
    name: String,
    key: SealKey,
}

impl Sealer {
    /// The sealed message of `body` from this participant at step k in `epoch`.
    pub fn frame<B: Serialize>(&self, step: u64, epoch: u64, body: &B) -> Vec<u8> {
        let header = HeaderRef {
            protocol: PROTOCOL_VERSION,
            run: &self.run,
            source: &self.name,
            step,
            epoch,
        };
        self.key.seal(encode(header, body))
    }

    /// Appends the tag of this participant's key to an encoded message.
    pub fn seal(&self, message: Vec<u8>) -> Vec<u8> {
        self.key.seal(message)
    }

    /// The progress report (the heartbeat) in `epoch`.
    pub fn progress_frame(&self, progress: &Progress, epoch: u64) -> Vec<u8> {
        self.frame(progress.next_step, epoch, progress)
    }
}

/// How many consumed steps an input remembers, to tell a late repeat from a conflict: a
/// producer's sample of a step is sent while the run is at most a grant window past it, and
/// samples up to two windows ahead are buffered.
fn remembered(config: &RunConfig) -> usize {
    usize::try_from(config.window.max(1).saturating_mul(2)).unwrap_or(usize::MAX)
}

/// One participant instance's protocol state.
pub struct ParticipantCore {
    run: String,
    name: String,
    instance: u64,
    /// Topics it needs, each from one expected source.
    inputs: Vec<(Topic, String)>,
    config: RunConfig,
    buffers: BTreeMap<Topic, StepBuffer>,
    /// Steps below it may be computed.
    horizon: u64,
    /// Grants heard in this epoch: the first one ends the barrier.
    grants: u64,
    /// Events not yet due, in step order (and log order within a step).
    pending_events: VecDeque<ScheduledEvent>,
    /// Every event of the run's log known so far, in log order.
    event_log: Vec<ScheduledEvent>,
    epoch: u64,
    /// The checkpoint the run went back to and this participant's snapshot of it.
    restored: Option<(u64, Vec<u8>)>,
    /// Everything it sends is sealed with this instance's key.
    sealer: Sealer,
    /// The key of the time-master's messages.
    master_seal: SealKey,
    /// The keys of the instances in the run in this epoch, from the readiness reply: only
    /// samples sealed with their sender's are used (before it, only hellos).
    senders: BTreeMap<String, SealKey>,
    final_reports: Vec<Report>,
    /// Whom the time-master last said it waits to replace.
    lost: Vec<Lost>,
    rejections: RejectionCounts,
    /// Rejections not yet handed to the shell's log, with how many of their reason came before.
    unlogged: Vec<(Rejection, u64)>,
    /// The barrier of this epoch: inputs whose hello arrived, the master's barrier message.
    heard: BTreeSet<Topic>,
    heard_master: bool,
    /// The epoch whose readiness report is out, until its reply.
    reporting: Option<u64>,
    /// The epoch whose readiness report the time-master accepted.
    ready_in: Option<u64>,
    held: Vec<(Topic, Vec<u8>)>,
    progress: Progress,
}

impl ParticipantCore {
    /// The core of an instance the time-master answered: refused, or admitted with the run's
    /// configuration and its keys.
    pub fn accept(
        run: &str,
        name: &str,
        instance: u64,
        inputs: Vec<(Topic, String)>,
        reply: JoinReply,
    ) -> Result<ParticipantCore, CoreStop> {
        let admission = match reply {
            JoinReply::Accepted(a) => a,
            JoinReply::Refused(why) => return Err(CoreStop::Refused(why)),
        };
        let config = admission.config;
        let buffers = inputs
            .iter()
            .map(|(t, _)| (*t, StepBuffer::new(remembered(&config))))
            .collect();
        let event_log = config.events.clone();
        let mut pending: Vec<ScheduledEvent> = config.events.clone();
        pending.sort_by_key(|e| e.step);
        Ok(ParticipantCore {
            run: run.to_string(),
            name: name.to_string(),
            instance,
            inputs,
            buffers,
            horizon: 0,
            grants: 0,
            pending_events: pending.into(),
            event_log,
            epoch: 0,
            restored: None,
            sealer: Sealer {
                run: run.to_string(),
                name: name.to_string(),
                key: SealKey::new(&admission.key),
            },
            master_seal: SealKey::new(&admission.master_key),
            senders: BTreeMap::new(),
            final_reports: Vec::new(),
            lost: Vec::new(),
            rejections: RejectionCounts::default(),
            unlogged: Vec::new(),
            heard: BTreeSet::new(),
            heard_master: false,
            reporting: None,
            ready_in: None,
            held: Vec::new(),
            progress: Progress {
                next_step: 0,
                request: None,
                finished: false,
                rejected: 0,
                digest: None,
                conflict: None,
            },
            config,
        })
    }

    /// One more input, before the barrier (for inputs the run's configuration reveals).
    pub fn add_input(&mut self, topic: Topic, source: &str) {
        self.inputs.push((topic, source.to_string()));
        self.buffers
            .insert(topic, StepBuffer::new(remembered(&self.config)));
    }

    pub fn config(&self) -> &RunConfig {
        &self.config
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn run(&self) -> &str {
        &self.run
    }

    pub fn instance(&self) -> u64 {
        self.instance
    }

    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// Steps below it may be computed.
    pub fn horizon(&self) -> u64 {
        self.horizon
    }

    pub fn inputs(&self) -> &[(Topic, String)] {
        &self.inputs
    }

    pub fn event_log(&self) -> &[ScheduledEvent] {
        &self.event_log
    }

    pub fn lost(&self) -> &[Lost] {
        &self.lost
    }

    pub fn rejections(&self) -> &RejectionCounts {
        &self.rejections
    }

    /// The rejections since the last call, for the shell's log, each with how many of its
    /// reason came before it.
    pub fn take_rejections(&mut self) -> Vec<(Rejection, u64)> {
        std::mem::take(&mut self.unlogged)
    }

    /// What seals its messages, for a thread of the shell that sends on its own.
    pub fn sealer(&self) -> &Sealer {
        &self.sealer
    }

    fn sealed<B: Serialize>(&self, step: u64, body: &B) -> Vec<u8> {
        self.sealer.frame(step, self.epoch, body)
    }

    /// The probe sent on every output until the barrier is passed.
    pub fn hello(&self) -> Vec<u8> {
        self.sealed(0, &Data::<()>::Hello)
    }

    /// The sample of step k on an output.
    pub fn sample_frame<T: Serialize>(&self, k: u64, sample: &T) -> Vec<u8> {
        self.sealed(k, &Data::Sample(sample))
    }

    /// The samples of steps `first`, `first + 1`, … in one message.
    pub fn batch_frame<T: Serialize>(&self, first: u64, samples: &[T]) -> Vec<u8> {
        let data: Data<&T> = Data::Batch(samples.iter().collect());
        self.sealed(first, &data)
    }

    /// Its snapshot at checkpoint step k, for the time-master's store.
    pub fn snapshot_frame(&self, k: u64, state: Vec<u8>) -> Vec<u8> {
        self.sealed(k, &Snapshot { state })
    }

    pub fn progress(&self) -> &Progress {
        &self.progress
    }

    /// The progress report (also the heartbeat).
    pub fn progress_frame(&self) -> Vec<u8> {
        self.sealer.progress_frame(&self.progress, self.epoch)
    }

    /// The next step it will compute (all below are done).
    pub fn set_next_step(&mut self, k: u64) {
        self.progress.next_step = k;
    }

    /// A blocking participant asks to be granted up to `step` (never less than before).
    pub fn request(&mut self, step: u64) {
        self.progress.request = Some(self.progress.request.map_or(step, |r| r.max(step)));
    }

    /// Its work is done, at `steps_done`, with the digest of what it recorded (the recorder).
    pub fn finish(&mut self, steps_done: u64, digest: Option<String>) {
        self.progress.next_step = steps_done;
        self.progress.digest = digest;
        self.progress.finished = true;
    }

    // The barrier.

    /// Whether the readiness report of this epoch is due: every input's hello and the master's
    /// barrier message (or its restore) arrived, and none was accepted or is out.
    pub fn ready_to_report(&self) -> bool {
        self.heard_master
            && self.reporting.is_none()
            && self.ready_in != Some(self.epoch)
            && self.inputs.iter().all(|(t, _)| self.heard.contains(t))
    }

    /// The readiness report; data frames are held until its reply.
    pub fn ready_report(&mut self) -> Vec<u8> {
        self.reporting = Some(self.epoch);
        self.sealed(0, &())
    }

    /// Opens the sealed reply to the readiness report.
    pub fn open_ready_reply(&self, frame: &[u8]) -> Result<ReadyReply, WireError> {
        let message = self.master_seal.open(frame)?;
        decode::<ReadyReply>(message, &self.run).map(|(_, r)| r)
    }

    /// The reply to the readiness report: `true` once accepted in this epoch (then only samples
    /// sealed by the instances it names count). The frames held meanwhile are taken then.
    pub fn on_ready_reply(&mut self, reply: ReadyReply) -> Result<bool, CoreStop> {
        let reported = self.reporting.take();
        let accepted = match reply {
            ReadyReply::Ready(keys) if reported == Some(self.epoch) => {
                self.senders = keys
                    .iter()
                    .map(|k| (k.name.clone(), SealKey::new(&k.key)))
                    .collect();
                self.ready_in = Some(self.epoch);
                true
            }
            // Of an epoch this core has left (a restore came meanwhile), or not yet: report
            // again.
            ReadyReply::Ready(_) | ReadyReply::NotYet(_) => false,
            ReadyReply::Refused(why) => return Err(CoreStop::Refused(format!("ready: {why}"))),
        };
        for (topic, frame) in std::mem::take(&mut self.held) {
            self.on_data(topic, &frame)?;
        }
        Ok(accepted)
    }

    /// Whether a grant of this epoch arrived: the barrier is passed.
    pub fn barrier_passed(&self) -> bool {
        self.grants > 0
    }

    /// Whether the master's barrier message (or restore) of this epoch arrived.
    pub fn heard_master(&self) -> bool {
        self.heard_master
    }

    /// The inputs whose hello has not arrived in this epoch.
    pub fn inputs_not_heard(&self) -> Vec<&'static str> {
        self.inputs
            .iter()
            .filter(|(t, _)| !self.heard.contains(t))
            .map(|(t, _)| t.name())
            .collect()
    }

    // Data.

    fn reject(&mut self, reason: &'static str, sender: &str, detail: impl FnOnce() -> String) {
        let seen = self.rejections.add(reason, sender);
        self.progress.rejected = self.rejections.total();
        self.unlogged.push((
            Rejection {
                reason,
                sender: sender.to_string(),
                detail: detail(),
            },
            seen,
        ));
    }

    /// Checks a data message's seal with its sender's key, or, before the readiness reply told
    /// the keys, lets only a hello through unchecked (it carries nothing but its route).
    fn open_data<'a>(&self, topic: Topic, frame: &'a [u8]) -> Result<&'a [u8], WireError> {
        if !self.senders.is_empty() {
            return open_from(frame, &self.run, |name| self.senders.get(name).cloned());
        }
        let message = unsealed(frame)?;
        match decode_data(topic, message, &self.run)? {
            (_, None) => Ok(message),
            (header, Some(_)) => Err(WireError::UnknownSender(header.source.to_string())),
        }
    }

    /// Whether a frame waits for the readiness reply: a sample, while the report is out.
    fn hold(&mut self, topic: Topic, frame: &[u8]) -> bool {
        if self.reporting.is_none() || self.held.len() >= HELD_FRAMES {
            return false;
        }
        let is_hello = unsealed(frame)
            .and_then(|m| decode_data(topic, m, &self.run))
            .is_ok_and(|(_, samples)| samples.is_none());
        if !is_hello {
            self.held.push((topic, frame.to_vec()));
        }
        !is_hello
    }

    /// A data frame of `topic`: its samples are buffered or rejected; returns the topic for a
    /// valid hello.
    pub fn on_data(&mut self, topic: Topic, frame: &[u8]) -> Result<Option<Topic>, CoreStop> {
        if self.hold(topic, frame) {
            return Ok(None);
        }
        let decoded = self
            .open_data(topic, frame)
            .and_then(|message| decode_data(topic, message, &self.run));
        let (header, samples) = match decoded {
            Ok(v) => v,
            Err(e) => {
                let sender = unsealed(frame)
                    .and_then(|m| decode_data(topic, m, &self.run))
                    .map_or_else(|_| "?".to_string(), |(h, _)| h.source.to_string());
                self.reject(reason_of(&e), &sender, || {
                    format!("on {}: {e}", topic.name())
                });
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
            self.heard.insert(topic);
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
                    self.progress.conflict = Some(conflict.clone());
                    return Err(CoreStop::Conflict(conflict));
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
                    if let Some(buffer) = self.buffers.get_mut(&topic) {
                        buffer.insert(k, sample);
                    }
                }
            }
        }
        Ok(None)
    }

    /// Whether a sample of step k on `topic` may be buffered.
    fn check_step(&mut self, topic: Topic, k: u64, sample: &AnySample) -> Result<(), Refusal> {
        let mut buffer = self.buffers.get_mut(&topic);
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

    /// Whether the sample of `topic` for step k has arrived.
    pub fn has(&self, topic: Topic, k: u64) -> bool {
        self.buffers.get(&topic).is_some_and(|b| b.contains(k))
    }

    /// Takes the sample of `topic` for step k if it has arrived; the steps before it are then
    /// consumed.
    pub fn take(&mut self, topic: Topic, k: u64) -> Option<AnySample> {
        self.buffers.get_mut(&topic)?.take(k)
    }

    /// The first step of `topic` not consumed.
    pub fn next_of(&self, topic: Topic) -> Option<u64> {
        self.buffers.get(&topic).map(|b| b.next())
    }

    /// The events that apply from step k on (scheduled at k or before, not yet returned).
    pub fn due_events(&mut self, k: u64) -> Vec<ScheduledEvent> {
        let mut due = Vec::new();
        while let Some(e) = self.pending_events.front().filter(|e| e.step <= k) {
            due.push(*e);
            self.pending_events.pop_front();
        }
        due
    }

    // The time-master's messages.

    /// A frame on the grant key: returns the message it applied (None for one rejected or of an
    /// older epoch); the end of the run, a restore and a replacement are [`CoreStop`]s.
    pub fn on_master(&mut self, frame: &[u8]) -> Result<Option<MasterMessage>, CoreStop> {
        let decoded = self
            .master_seal
            .open(frame)
            .and_then(|message| decode::<MasterMessage>(message, &self.run));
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
                    return Err(CoreStop::Aborted(format!(
                        "a grant of epoch {epoch} reached `{}` in epoch {}: a restore was missed",
                        self.name, self.epoch
                    )));
                }
                let expected = self.event_log.len() as u64;
                if *first_event != expected {
                    return Err(CoreStop::Aborted(format!(
                        "event log out of order: expected event {expected}, the grant starts at \
                         {first_event}"
                    )));
                }
                self.event_log.extend(events.iter().copied());
                // Injected events may land before events of the scenario already waiting: keep
                // the queue in step order, and in log order within a step (a stable sort), as
                // the in-process runner orders a replayed log.
                self.pending_events.extend(events.iter().copied());
                self.pending_events
                    .make_contiguous()
                    .sort_by_key(|e| e.step);
                self.horizon = self.horizon.max(*horizon);
                self.grants += 1;
            }
            MasterMessage::Finished(reports) => {
                self.final_reports = reports.clone();
                return Err(CoreStop::Finished);
            }
            MasterMessage::Abort(why) => return Err(CoreStop::Aborted(why.clone())),
            MasterMessage::Recovering(lost) => self.lost = lost.clone(),
            MasterMessage::Restore(point) if point.epoch > self.epoch => {
                self.restore(point)?;
                return Err(CoreStop::Restoring(point.step));
            }
            // Repeated until everyone is ready again: it stands for the barrier message.
            MasterMessage::Restore(point) if point.epoch == self.epoch => self.heard_master = true,
            MasterMessage::Restore(_) => {}
            MasterMessage::Barrier => self.heard_master = true,
        }
        Ok(Some(msg))
    }

    /// Resets the core to a checkpoint in the restore's epoch: nothing buffered is kept (it is
    /// sent again), inputs are consumed up to the checkpoint, the events from its step on are
    /// due again, and the barrier is passed again.
    fn restore(&mut self, point: &RestorePoint) -> Result<(), CoreStop> {
        if point.instance_of(&self.name) != Some(self.instance) {
            return Err(CoreStop::Replaced(self.name.clone()));
        }
        let k = point.step;
        let snapshot = point.snapshot_of(&self.name).ok_or_else(|| {
            CoreStop::Aborted(format!(
                "the checkpoint of step {k} has no snapshot of `{}`",
                self.name
            ))
        })?;
        self.restored = Some((k, snapshot.to_vec()));
        self.epoch = point.epoch;
        // The instances of the new epoch (a replacement has a key of its own) are told at its
        // barrier, which the restore message stands in for.
        self.senders.clear();
        self.heard.clear();
        self.heard_master = true;
        self.reporting = None;
        self.held.clear();
        self.grants = 0;
        self.lost.clear();
        self.progress.next_step = k;
        self.progress.request = None;
        self.progress.finished = false;
        for buffer in self.buffers.values_mut() {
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
        self.pending_events = events.into();
        self.event_log = point.events.clone();
        Ok(())
    }

    /// The checkpoint the run went back to and this participant's snapshot of it, once.
    pub fn take_restored(&mut self) -> Option<(u64, Vec<u8>)> {
        self.restored.take()
    }

    /// The reports the time-master sent with the end of the run, once.
    pub fn take_final_reports(&mut self) -> Vec<Report> {
        std::mem::take(&mut self.final_reports)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seal::random_key;
    use crate::wire::{Admission, SenderKey};
    use skidsim_model::events::Event;

    const RUN: &str = "run-1";

    /// A controller's core reading forces from `wind`, admitted with a fresh key; and the
    /// sealers of the time-master and of `wind`, and `wind`'s key.
    struct Fixture {
        core: ParticipantCore,
        master: Sealer,
        wind: Sealer,
        wind_key: crate::seal::KeyBytes,
    }

    fn sealer(name: &str, key: &crate::seal::KeyBytes) -> Sealer {
        Sealer {
            run: RUN.into(),
            name: name.into(),
            key: SealKey::new(key),
        }
    }

    fn fixture(events: Vec<ScheduledEvent>) -> Fixture {
        let (key, master_key, wind_key) = (random_key(), random_key(), random_key());
        let config = RunConfig {
            scenario_toml: String::new(),
            events,
            steps: 100,
            window: 8,
            force_from: Some("wind".into()),
            checkpoint_every: 10,
        };
        let reply = JoinReply::Accepted(Box::new(Admission {
            config,
            key,
            master_key,
        }));
        let core = ParticipantCore::accept(
            RUN,
            "controller",
            7,
            vec![(Topic::Force, "wind".into())],
            reply,
        )
        .unwrap();
        Fixture {
            core,
            master: sealer(MASTER_NAME, &master_key),
            wind: sealer("wind", &wind_key),
            wind_key,
        }
    }

    fn force(x: f64) -> [f64; 3] {
        [x, 0.0, 0.0]
    }

    fn grant(
        f: &Fixture,
        epoch: u64,
        horizon: u64,
        first_event: u64,
        events: Vec<ScheduledEvent>,
    ) -> Vec<u8> {
        let grant = MasterMessage::Grant {
            horizon,
            first_event,
            events,
        };
        f.master.frame(0, epoch, &grant)
    }

    /// Passes the barrier: the hello and the master's barrier message heard, the report
    /// accepted with `wind`'s key, the first grant.
    fn pass_barrier(f: &mut Fixture) {
        let hello = f.wind.frame(0, 0, &Data::<()>::Hello);
        assert_eq!(f.core.on_data(Topic::Force, &hello), Ok(Some(Topic::Force)));
        assert!(
            !f.core.ready_to_report(),
            "the master's barrier message is missing"
        );
        let barrier = f.master.frame(0, 0, &MasterMessage::Barrier);
        f.core.on_master(&barrier).unwrap();
        assert!(f.core.ready_to_report());
        f.core.ready_report();
        let keys = vec![SenderKey {
            name: "wind".into(),
            instance: 1,
            key: f.wind_key,
        }];
        assert_eq!(f.core.on_ready_reply(ReadyReply::Ready(keys)), Ok(true));
        assert!(!f.core.ready_to_report(), "reported once an epoch");
        let g = grant(f, 0, 8, f.core.event_log().len() as u64, vec![]);
        f.core.on_master(&g).unwrap();
        assert!(f.core.barrier_passed());
    }

    fn reasons(core: &ParticipantCore) -> Vec<(&'static str, u64)> {
        core.rejections().by_reason().into_iter().collect()
    }

    #[test]
    fn samples_that_arrive_during_the_readiness_report_wait_for_the_keys_of_its_reply() {
        let mut f = fixture(vec![]);
        let hello = f.wind.frame(0, 0, &Data::<()>::Hello);
        f.core.on_data(Topic::Force, &hello).unwrap();
        f.core
            .on_master(&f.master.frame(0, 0, &MasterMessage::Barrier))
            .unwrap();
        f.core.ready_report();
        let early = f.wind.frame(0, 0, &Data::Sample(force(1.0)));
        assert_eq!(f.core.on_data(Topic::Force, &early), Ok(None));
        assert!(!f.core.has(Topic::Force, 0), "held, not yet used");
        let keys = vec![SenderKey {
            name: "wind".into(),
            instance: 1,
            key: f.wind_key,
        }];
        f.core.on_ready_reply(ReadyReply::Ready(keys)).unwrap();
        assert_eq!(
            f.core.take(Topic::Force, 0),
            Some(AnySample::Force(force(1.0)))
        );
        assert!(reasons(&f.core).is_empty());
    }

    #[test]
    fn a_sample_not_sealed_by_its_sender_is_rejected_and_counted() {
        let mut f = fixture(vec![]);
        pass_barrier(&mut f);
        let mallory = sealer("wind", &random_key());
        let forged = mallory.frame(0, 0, &Data::Sample(force(9.0)));
        assert_eq!(f.core.on_data(Topic::Force, &forged), Ok(None));
        let stranger = sealer("mallory", &random_key()).frame(0, 0, &Data::Sample(force(9.0)));
        f.core.on_data(Topic::Force, &stranger).unwrap();
        assert!(!f.core.has(Topic::Force, 0));
        assert_eq!(
            reasons(&f.core),
            [("unauthenticated", 1), ("unknown sender", 1)]
        );
        assert_eq!(f.core.progress().rejected, 2);
        let logged = f.core.take_rejections();
        assert_eq!(logged.len(), 2);
        assert_eq!(logged[0].0.sender, "wind");
        assert!(
            f.core.take_rejections().is_empty(),
            "handed to the log once"
        );
    }

    #[test]
    fn a_repeat_is_a_duplicate_and_a_different_sample_of_a_step_a_conflict() {
        let mut f = fixture(vec![]);
        pass_barrier(&mut f);
        let first = f.wind.frame(3, 0, &Data::Sample(force(1.0)));
        f.core.on_data(Topic::Force, &first).unwrap();
        f.core.on_data(Topic::Force, &first).unwrap();
        assert_eq!(reasons(&f.core), [("duplicate", 1)]);
        let other = f.wind.frame(3, 0, &Data::Sample(force(2.0)));
        assert!(matches!(
            f.core.on_data(Topic::Force, &other),
            Err(CoreStop::Conflict(_))
        ));
        assert!(
            f.core.progress().conflict.is_some(),
            "reported with the progress"
        );
    }

    #[test]
    fn a_different_sample_of_a_consumed_step_is_a_conflict_and_a_repeat_is_from_the_past() {
        let mut f = fixture(vec![]);
        pass_barrier(&mut f);
        let first = f
            .wind
            .frame(0, 0, &Data::Batch(vec![force(0.0), force(1.0)]));
        f.core.on_data(Topic::Force, &first).unwrap();
        assert!(f.core.take(Topic::Force, 1).is_some());
        assert_eq!(f.core.next_of(Topic::Force), Some(2));
        f.core
            .on_data(Topic::Force, &f.wind.frame(1, 0, &Data::Sample(force(1.0))))
            .unwrap();
        assert_eq!(reasons(&f.core), [("from the past", 1)]);
        let changed = f.wind.frame(1, 0, &Data::Sample(force(5.0)));
        assert!(matches!(
            f.core.on_data(Topic::Force, &changed),
            Err(CoreStop::Conflict(_))
        ));
    }

    #[test]
    fn samples_beyond_the_run_the_window_or_finite_numbers_are_rejected() {
        let mut f = fixture(vec![]);
        pass_barrier(&mut f);
        for (k, x) in [(100, 1.0), (16, 1.0), (2, f64::NAN)] {
            let frame = f.wind.frame(k, 0, &Data::Sample(force(x)));
            f.core.on_data(Topic::Force, &frame).unwrap();
        }
        assert_eq!(
            reasons(&f.core),
            [
                ("invalid values", 1),
                ("out of range", 1),
                ("too far ahead", 1)
            ]
        );
    }

    #[test]
    fn grants_deliver_their_events_in_step_order_and_in_log_order() {
        let terrain = |step, a1| ScheduledEvent {
            step,
            event: Event::Disturbance([a1, 0.0, 0.0]),
        };
        let mut f = fixture(vec![terrain(5, 1.0)]);
        pass_barrier(&mut f);
        let g = grant(&f, 0, 20, 1, vec![terrain(3, 2.0), terrain(5, 3.0)]);
        f.core.on_master(&g).unwrap();
        assert_eq!(f.core.horizon(), 20);
        assert_eq!(f.core.due_events(4), [terrain(3, 2.0)]);
        assert_eq!(f.core.due_events(5), [terrain(5, 1.0), terrain(5, 3.0)]);
        assert_eq!(f.core.event_log().len(), 3);
        let gap = grant(&f, 0, 30, 7, vec![]);
        assert!(matches!(f.core.on_master(&gap), Err(CoreStop::Aborted(_))));
    }

    fn restore_point(epoch: u64, step: u64, instance: u64) -> MasterMessage {
        MasterMessage::Restore(Box::new(RestorePoint {
            epoch,
            step,
            events: vec![],
            snapshots: vec![("controller".into(), vec![1, 2, 3])],
            instances: vec![("controller".into(), instance)],
        }))
    }

    #[test]
    fn a_restore_resets_the_core_to_its_checkpoint_in_a_new_epoch() {
        let mut f = fixture(vec![]);
        pass_barrier(&mut f);
        f.core
            .on_data(Topic::Force, &f.wind.frame(0, 0, &Data::Sample(force(0.0))))
            .unwrap();
        f.core.set_next_step(7);
        let restore = f.master.frame(0, 1, &restore_point(1, 0, 7));
        assert_eq!(f.core.on_master(&restore), Err(CoreStop::Restoring(0)));
        assert_eq!(f.core.epoch(), 1);
        assert_eq!(f.core.take_restored(), Some((0, vec![1, 2, 3])));
        assert!(
            !f.core.has(Topic::Force, 0),
            "what was buffered is sent again"
        );
        assert!(!f.core.barrier_passed() && f.core.heard_master());
        assert_eq!(f.core.progress().next_step, 0);
        // Of the old epoch, and before the keys of the new one: not used.
        let old = f.wind.frame(1, 0, &Data::Sample(force(1.0)));
        f.core.on_data(Topic::Force, &old).unwrap();
        assert!(!f.core.has(Topic::Force, 1));
        assert_eq!(f.core.take_rejections().len(), 1);
        assert_eq!(
            f.core.on_master(&restore),
            Ok(Some(restore_point(1, 0, 7))),
            "repeated"
        );
    }

    #[test]
    fn a_restore_that_names_another_instance_means_this_one_was_replaced() {
        let mut f = fixture(vec![]);
        pass_barrier(&mut f);
        let restore = f.master.frame(0, 1, &restore_point(1, 0, 8));
        assert_eq!(
            f.core.on_master(&restore),
            Err(CoreStop::Replaced("controller".into()))
        );
    }

    #[test]
    fn a_refused_join_is_a_stop() {
        let refused = ParticipantCore::accept(RUN, "x", 1, vec![], JoinReply::Refused("no".into()));
        assert!(matches!(refused, Err(CoreStop::Refused(why)) if why == "no"));
    }
}
