//! The time-master as a pure state machine: joins, the readiness barrier, conservative grants,
//! progress and heartbeats, the event log, coordinated checkpoints, recovery from a lost
//! participant, end of run. The `time-master` service feeds it what arrives over Zenoh and
//! publishes what it returns; time is passed in, never read.
//!
//! Grants follow HELICS's conservative time request/grant: the horizon is the lowest step any
//! blocking participant asked for, and never more than `window` steps beyond the slowest
//! participant, so buffers stay bounded and injected events have a place to land.
//!
//! Checkpoints are a consistent cut "everyone at step K": the horizon stops at K until every
//! participant has sent its snapshot of K. When a participant vanishes or hangs, the master
//! stops granting, waits for a replacement to join, sends everyone the last complete checkpoint
//! in a new epoch, and resumes from its step after a new readiness barrier; the samples from K
//! on are computed again, identically.

use std::collections::BTreeMap;

use skidsim_protocol::events::{Event, ScheduledEvent};

use skidsim_protocol::inject::{parse_inject, InjectReply};
use skidsim_protocol::saved::{Checkpoint, SavedRun};
use skidsim_protocol::seal::{random_key, KeyBytes, SealKey};
use skidsim_protocol::wire::{
    Admission, JoinReply, Lost, MasterMessage, Progress, ReadyReply, Report, RestorePoint, Role,
    RunConfig, SenderKey, PROTOCOL_VERSION,
};

/// A participant whose heartbeat (every 50 ms) came within this long is alive for the stall
/// rule: a run stalls only while everyone is alive; a silent one (stopped, paused) is the
/// heartbeat timeout's to judge, or the run would go back once for the stall and again for it.
const ALIVE_WITHIN_MS: u64 = 500;
/// Where the run is.
#[derive(Clone, Debug, PartialEq)]
pub enum Phase {
    /// Waiting for every expected participant to join and be ready.
    Barrier,
    Running,
    /// Participants were lost: waiting for their replacements to join.
    Recovering,
    /// Everyone was told to restore the last checkpoint: waiting for them to be ready again.
    Restoring,
    Finished,
    Failed(String),
}

#[derive(Clone, Debug)]
struct Member {
    role: Role,
    joined: bool,
    blocking: bool,
    ready: bool,
    instance: u64,
    /// The key the instance that joined seals with ([`skidsim_protocol::seal`]).
    key: KeyBytes,
    progress: Progress,
    /// Messages rejected by the instances it replaced: its count in the reports is the run's.
    rejected_by_replaced: u64,
    /// When it was last heard from, in the caller's milliseconds.
    last_heard_ms: u64,
    /// Why it was lost, until its replacement joins.
    lost: Option<Lost>,
}

/// The master's configuration.
#[derive(Clone, Debug)]
pub struct MasterConfig {
    pub run: RunConfig,
    /// Every participant the run needs, by name.
    pub expected: Vec<(String, Role)>,
    /// A participant not heard from for this long has hung.
    pub heartbeat_timeout_ms: u64,
    /// A run in which no participant's step advances for this long, everyone alive, has
    /// stalled (a sample lost in flight): it goes back to the last checkpoint (0: never).
    pub stall_timeout_ms: u64,
    /// How long to wait for the replacement of a lost participant before failing the run.
    pub recovery_timeout_ms: u64,
    /// Paced runs grant at most this many steps per millisecond of wall time (a multiple of real
    /// time: to watch a run live, or to give clients that act on the wall clock time to act).
    pub steps_per_ms: Option<f64>,
}

/// Why an injection was refused.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum InjectError {
    #[error("step {requested} is already granted (the run may compute up to step {granted}); inject at {granted} or later")]
    Past { requested: u64, granted: u64 },
    #[error("step {requested} is beyond the end of the run ({steps} steps)")]
    AfterEnd { requested: u64, steps: u64 },
    #[error("the run is {0}: nothing can be injected")]
    NotRunning(&'static str),
}

pub struct TimeMaster {
    config: MasterConfig,
    members: BTreeMap<String, Member>,
    phase: Phase,
    /// Steps below this are granted.
    granted: u64,
    /// Every event of the run, in the order delivered: the scenario's, then the injected ones.
    log: Vec<ScheduledEvent>,
    /// How many of `log` the participants have been sent (the scenario's are sent at join).
    delivered: usize,
    grant_pending: bool,
    epoch: u64,
    /// The checkpoint being gathered: the horizon stops at its step until it is complete.
    cut: Option<u64>,
    gathering: BTreeMap<String, Vec<u8>>,
    /// The last complete checkpoint.
    last: Option<Checkpoint>,
    /// While restoring: what every participant was told.
    restoring: Option<RestorePoint>,
    /// When recovery began, in the caller's milliseconds.
    recovering_since_ms: u64,
    /// How many restores the run went through.
    restores: u64,
    /// When (caller's ms) a participant's step last advanced, or the run last (re)started.
    advanced_ms: u64,
    /// How many times the run stalled and went back to a checkpoint, and the slowest step of
    /// the last stall: a second stall there fails the run.
    stalls: u64,
    stalled_at: Option<u64>,
    /// A paced run's clock: when (caller's ms) it began running at which step, and the step the
    /// wall clock allows now.
    pace_origin: Option<(u64, u64)>,
    pace_limit: Option<u64>,
    /// The key of this master's messages, given to every participant that joins.
    master_key: KeyBytes,
}

impl TimeMaster {
    pub fn new(config: MasterConfig) -> Self {
        let members = config
            .expected
            .iter()
            .map(|(name, role)| {
                let member = Member {
                    role: *role,
                    joined: false,
                    blocking: false,
                    ready: false,
                    instance: 0,
                    key: [0; 32],
                    progress: Progress {
                        next_step: 0,
                        request: None,
                        finished: false,
                        rejected: 0,
                        digest: None,
                        conflict: None,
                    },
                    rejected_by_replaced: 0,
                    last_heard_ms: 0,
                    lost: None,
                };
                (name.clone(), member)
            })
            .collect();
        let log = config.run.events.clone();
        let delivered = log.len();
        let cut = config.run.is_checkpoint(0).then_some(0);
        TimeMaster {
            config,
            members,
            phase: Phase::Barrier,
            granted: 0,
            log,
            delivered,
            grant_pending: false,
            epoch: 0,
            cut,
            gathering: BTreeMap::new(),
            last: None,
            restoring: None,
            recovering_since_ms: 0,
            restores: 0,
            advanced_ms: 0,
            stalls: 0,
            stalled_at: None,
            pace_origin: None,
            pace_limit: None,
            master_key: random_key(),
        }
    }

    /// A master that continues a saved run: after the readiness barrier, everyone restores its
    /// checkpoint instead of starting from step 0. The epochs start again from 0, as the new
    /// participants do: nothing of the old processes is left to tell apart.
    pub fn resume(config: MasterConfig, saved: SavedRun) -> Self {
        let mut master = TimeMaster::new(MasterConfig {
            run: RunConfig {
                events: saved.events,
                ..config.run
            },
            ..config
        });
        master.last = Some(saved.checkpoint);
        master.cut = None;
        master
    }

    pub fn phase(&self) -> &Phase {
        &self.phase
    }

    pub fn steps(&self) -> u64 {
        self.config.run.steps
    }

    pub fn granted(&self) -> u64 {
        self.granted
    }

    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// How many times the run went back to a checkpoint.
    pub fn restores(&self) -> u64 {
        self.restores
    }

    /// How many times the run stalled (and went back to a checkpoint).
    pub fn stalls(&self) -> u64 {
        self.stalls
    }

    /// The run's event log so far.
    pub fn event_log(&self) -> &[ScheduledEvent] {
        &self.log
    }

    /// What a new time-master would need to resume the run now, once a checkpoint exists.
    pub fn saved_run(&self) -> Option<SavedRun> {
        Some(SavedRun {
            run: self.config.run.clone(),
            events: self.log.clone(),
            checkpoint: self.last.clone()?,
        })
    }

    /// The key this master seals its messages with.
    pub fn master_key(&self) -> SealKey {
        SealKey::new(&self.master_key)
    }

    /// The instance of `name` in the run and its key, once it has joined: only messages sealed
    /// with that key are its.
    pub fn sender_key(&self, name: &str) -> Option<(u64, SealKey)> {
        let member = self.members.get(name).filter(|m| m.joined)?;
        Some((member.instance, SealKey::new(&member.key)))
    }

    /// The participants lost and not yet replaced.
    pub fn lost(&self) -> Vec<Lost> {
        self.members
            .values()
            .filter_map(|m| m.lost.clone())
            .collect()
    }

    /// A participant asks to join. During recovery, the replacement of a lost participant
    /// joins this way too.
    #[allow(clippy::too_many_arguments)]
    pub fn join(
        &mut self,
        name: &str,
        protocol: u32,
        role: Role,
        blocking: bool,
        instance: u64,
        now_ms: u64,
    ) -> JoinReply {
        if protocol != PROTOCOL_VERSION {
            return JoinReply::Refused(format!(
                "protocol version {protocol} of `{name}` is incompatible with the time-master's version {PROTOCOL_VERSION}"
            ));
        }
        let phase = self.phase.clone();
        let Some(member) = self.members.get_mut(name) else {
            let expected: Vec<&str> = self.members.keys().map(String::as_str).collect();
            return JoinReply::Refused(format!(
                "`{name}` is not a participant of this run (expected: {})",
                expected.join(", ")
            ));
        };
        let replacing = phase == Phase::Recovering && member.lost.is_some();
        if phase != Phase::Barrier && !replacing {
            return JoinReply::Refused(format!(
                "`{name}` cannot join: the run has already started"
            ));
        }
        if member.role != role {
            return JoinReply::Refused(format!(
                "`{name}` joins as {}, the run expects it as {}",
                role.name(),
                member.role.name()
            ));
        }
        if member.joined && member.instance != instance {
            // Whoever joined first holds the name until its token vanishes: a second instance
            // must not take over the run's samples, and the one it would displace must not
            // lose its place silently.
            return JoinReply::Refused(format!(
                "`{name}` has already joined (another instance is in the run)"
            ));
        }
        if !member.joined || member.instance != instance {
            member.key = random_key();
        }
        member.joined = true;
        member.blocking = blocking;
        member.instance = instance;
        member.last_heard_ms = now_ms;
        member.lost = None;
        let admission = Admission {
            config: self.config.run.clone(),
            key: member.key,
            master_key: self.master_key,
        };
        if replacing && self.members.values().all(|m| m.lost.is_none()) {
            self.start_restore(now_ms);
        }
        JoinReply::Accepted(Box::new(admission))
    }

    /// A participant has heard every input it needs (in `epoch`). Once everyone has joined, it
    /// gets the keys of the run's instances; before, or for a report of an epoch the run has
    /// left, it is told to report again.
    pub fn ready(&mut self, name: &str, epoch: u64, now_ms: u64) -> ReadyReply {
        if epoch != self.epoch {
            return ReadyReply::NotYet(format!(
                "`{name}` is ready in epoch {epoch}, the run is in epoch {}",
                self.epoch
            ));
        }
        if !self.members.get(name).is_some_and(|m| m.joined) {
            return ReadyReply::Refused(format!("`{name}` has not joined"));
        }
        if let Some((waiting, _)) = self.members.iter().find(|(_, m)| !m.joined) {
            return ReadyReply::NotYet(format!("waiting for `{waiting}` to join"));
        }
        let keys = self
            .members
            .iter()
            .map(|(name, m)| SenderKey {
                name: name.clone(),
                instance: m.instance,
                key: m.key,
            })
            .collect();
        let member = self.members.get_mut(name).expect("checked above");
        member.ready = true;
        member.last_heard_ms = now_ms;
        let waiting = matches!(self.phase, Phase::Barrier | Phase::Restoring);
        if waiting && self.members.values().all(|m| m.ready) {
            if self.phase == Phase::Barrier && self.last.is_some() {
                // A resumed run: everyone restores the saved checkpoint first.
                self.start_restore(now_ms);
            } else {
                self.phase = Phase::Running;
                self.restoring = None;
                self.grant_pending = true;
                self.pace_origin = Some((now_ms, self.granted));
                self.advanced_ms = now_ms;
            }
        }
        ReadyReply::Ready(keys)
    }

    /// A progress report (also the heartbeat); reports of unknown or lost participants are
    /// ignored. One of an earlier epoch is no progress, but it is a heartbeat: the instance that
    /// joined sealed it (the caller checks the seal), and it is alive, busy with the steps of
    /// the epoch it has not yet left (it reads the restore once it next waits).
    pub fn progress(&mut self, name: &str, epoch: u64, progress: Progress, now_ms: u64) {
        if let Some(conflict) = &progress.conflict {
            // Whatever its epoch: a producer's key made two different samples.
            self.fail(format!("`{name}` received {conflict}"));
            return;
        }
        if epoch > self.epoch {
            return;
        }
        let Some(member) = self
            .members
            .get_mut(name)
            .filter(|m| m.joined && m.lost.is_none())
        else {
            return;
        };
        member.last_heard_ms = now_ms;
        if epoch < self.epoch {
            return;
        }
        if progress.next_step > member.progress.next_step || progress.finished {
            self.advanced_ms = now_ms;
        }
        member.progress = progress;
    }

    /// A participant's snapshot at checkpoint `step`; returns the checkpoint once complete (for
    /// the caller to store), or why the snapshot was not taken.
    pub fn checkpoint(
        &mut self,
        name: &str,
        epoch: u64,
        step: u64,
        state: Vec<u8>,
    ) -> Result<Option<&Checkpoint>, String> {
        if epoch != self.epoch || self.phase != Phase::Running {
            return Err(format!(
                "snapshot of `{name}` at step {step} in epoch {epoch}: the run is {:?} in epoch {}",
                self.phase, self.epoch
            ));
        }
        if self.cut != Some(step) {
            return Err(format!(
                "snapshot of `{name}` at step {step}: the checkpoint being taken is {:?}",
                self.cut
            ));
        }
        if !self.members.get(name).is_some_and(|m| m.joined) {
            return Err(format!("snapshot of `{name}`, which has not joined"));
        }
        self.gathering.insert(name.to_string(), state);
        if self.gathering.len() < self.members.len() {
            return Ok(None);
        }
        self.last = Some(Checkpoint {
            step,
            snapshots: std::mem::take(&mut self.gathering),
        });
        self.cut = self.next_cut(step);
        self.grant_pending = true;
        Ok(self.last.as_ref())
    }

    /// The checkpoint after the one at `step`, if the run has one.
    fn next_cut(&self, step: u64) -> Option<u64> {
        let every = self.config.run.checkpoint_every;
        let next = step.checked_add(every)?;
        self.config.run.is_checkpoint(next).then_some(next)
    }

    /// A participant's liveliness token disappeared.
    pub fn vanished(&mut self, name: &str, instance: u64, now_ms: u64) {
        let Some(member) = self.members.get(name) else {
            return;
        };
        if member.instance != instance || !member.joined || member.progress.finished {
            return;
        }
        let why = format!("vanished at step {}", member.progress.next_step);
        self.lose(name, why, now_ms);
    }

    /// Takes a participant out of the run: recovery begins if a checkpoint allows it, else the
    /// run fails.
    fn lose(&mut self, name: &str, why: String, now_ms: u64) {
        let recoverable = self.last.is_some() && self.config.recovery_timeout_ms > 0;
        let phase = self.phase.clone();
        let Some(member) = self.members.get_mut(name) else {
            return;
        };
        match phase {
            Phase::Barrier => {
                // Not started yet: a replacement may simply join.
                member.joined = false;
                member.ready = false;
            }
            Phase::Running | Phase::Recovering | Phase::Restoring if recoverable => {
                tracing::warn!("time-master: `{name}` {why}: recovering from the last checkpoint");
                member.joined = false;
                member.ready = false;
                member.rejected_by_replaced += std::mem::take(&mut member.progress.rejected);
                member.lost = Some(Lost {
                    name: name.to_string(),
                    instance: member.instance,
                    why,
                });
                if phase != Phase::Recovering {
                    self.recovering_since_ms = now_ms;
                }
                self.phase = Phase::Recovering;
                self.restoring = None;
            }
            Phase::Running | Phase::Recovering | Phase::Restoring => {
                self.phase = Phase::Failed(format!("`{name}` {why}"));
            }
            Phase::Finished | Phase::Failed(_) => {}
        }
    }

    /// Everyone goes back to the last checkpoint, in a new epoch.
    fn start_restore(&mut self, now_ms: u64) {
        let Some(checkpoint) = self.last.clone() else {
            return;
        };
        self.epoch += 1;
        self.restores += 1;
        self.granted = checkpoint.step;
        self.delivered = self.log.len();
        self.cut = self.next_cut(checkpoint.step);
        self.gathering.clear();
        for member in self.members.values_mut() {
            member.ready = false;
            member.last_heard_ms = now_ms;
            member.progress = Progress {
                next_step: checkpoint.step,
                request: None,
                finished: false,
                rejected: member.progress.rejected,
                digest: None,
                conflict: None,
            };
        }
        let instances = self
            .members
            .iter()
            .map(|(n, m)| (n.clone(), m.instance))
            .collect();
        self.restoring = Some(RestorePoint {
            epoch: self.epoch,
            step: checkpoint.step,
            events: self.log.clone(),
            snapshots: checkpoint.snapshots.into_iter().collect(),
            instances,
        });
        self.recovering_since_ms = now_ms;
        self.phase = Phase::Restoring;
    }

    /// Checks the clocks: a participant not heard from within the heartbeat timeout, while the
    /// run runs or restores, has hung (and is lost); a recovery or a restore that did not end
    /// within the recovery timeout fails the run. While the run waits for a replacement nobody
    /// is judged hung: the restore that follows starts everyone's clock again.
    pub fn check_timeouts(&mut self, now_ms: u64) {
        match self.phase {
            Phase::Running => {
                if let Some((name, why)) = self.hung(now_ms) {
                    self.lose(&name, why, now_ms);
                } else if self.config.stall_timeout_ms > 0
                    && now_ms.saturating_sub(self.advanced_ms) > self.config.stall_timeout_ms
                    && self.members.iter().all(|(_, m)| {
                        m.progress.finished
                            || now_ms.saturating_sub(m.last_heard_ms) <= ALIVE_WITHIN_MS
                    })
                {
                    self.stalled(now_ms);
                }
            }
            Phase::Restoring => match self.hung(now_ms) {
                Some((name, why)) => self.lose(&name, why, now_ms),
                None => self.check_recovery_timeout(now_ms),
            },
            Phase::Recovering => self.check_recovery_timeout(now_ms),
            _ => {}
        }
    }

    /// The first participant in the run not heard from within the heartbeat timeout, and why
    /// it counts as hung.
    fn hung(&self, now_ms: u64) -> Option<(String, String)> {
        let timeout = self.config.heartbeat_timeout_ms;
        let (name, m) = self.members.iter().find(|(_, m)| {
            m.joined
                && m.lost.is_none()
                && !m.progress.finished
                && now_ms.saturating_sub(m.last_heard_ms) > timeout
        })?;
        let restoring = match self.phase {
            Phase::Restoring => " while restoring",
            _ => "",
        };
        let why = format!(
            "hung: no heartbeat for {} ms{restoring} (last step {})",
            now_ms - m.last_heard_ms,
            m.progress.next_step
        );
        Some((name.clone(), why))
    }

    /// Fails the run once its recovery (the wait for replacements, then the restore) has taken
    /// longer than the recovery timeout.
    fn check_recovery_timeout(&mut self, now_ms: u64) {
        let waited = now_ms.saturating_sub(self.recovering_since_ms);
        if waited <= self.config.recovery_timeout_ms {
            return;
        }
        let lost: Vec<String> = self
            .lost()
            .iter()
            .map(|l| format!("`{}` {}", l.name, l.why))
            .collect();
        let step = self.last.as_ref().map_or(0, |c| c.step);
        let what = if lost.is_empty() {
            "the participants did not become ready again".to_string()
        } else {
            format!("{}; no replacement joined", lost.join(", "))
        };
        self.phase = Phase::Failed(format!(
            "{what} within {waited} ms; the last checkpoint is at step {step}"
        ));
    }

    /// No step advanced for the stall timeout, everyone alive (a sample lost in flight): the
    /// run goes back to the last complete checkpoint in a new epoch, as after a lost
    /// participant but with nobody to replace, and computes the lost sample again. A second
    /// stall at the same slowest step is no lost sample: the run fails, naming who waits there
    /// for what.
    fn stalled(&mut self, now_ms: u64) {
        let waiting: Vec<(&String, &Member)> = self
            .members
            .iter()
            .filter(|(_, m)| !m.progress.finished)
            .collect();
        let Some(slowest) = waiting.iter().map(|(_, m)| m.progress.next_step).min() else {
            return;
        };
        let stalled_for = now_ms.saturating_sub(self.advanced_ms);
        let who: Vec<String> = waiting
            .iter()
            .filter(|(_, m)| m.progress.next_step == slowest)
            .map(|(name, m)| match m.progress.request {
                Some(request) if request > self.granted => {
                    format!("`{name}` waits for a grant of step {request}")
                }
                _ if slowest >= self.granted => {
                    format!("`{name}` waits for a grant of step {slowest}")
                }
                _ => format!("`{name}` waits for its inputs of step {slowest}"),
            })
            .collect();
        let others: Vec<String> = waiting
            .iter()
            .filter(|(_, m)| m.progress.next_step != slowest)
            .map(|(name, m)| format!("`{name}` at step {}", m.progress.next_step))
            .collect();
        let stall = format!(
            "no step advanced for {stalled_for} ms at step {slowest} (granted up to {}): {}{}",
            self.granted,
            who.join(", "),
            match others.is_empty() {
                true => String::new(),
                false => format!("; the others: {}", others.join(", ")),
            }
        );
        match &self.last {
            Some(checkpoint) if self.stalled_at != Some(slowest) => {
                tracing::warn!(
                    "time-master: the run stalled: {stall}; going back to the checkpoint of step {}",
                    checkpoint.step
                );
                self.stalls += 1;
                self.stalled_at = Some(slowest);
                self.start_restore(now_ms);
            }
            Some(_) => self.fail(format!("the run stalled twice at step {slowest}: {stall}")),
            None => self.fail(format!(
                "the run stalled before its first checkpoint: {stall}"
            )),
        }
    }

    /// Fails the run for a reason found outside the state machine.
    pub fn fail(&mut self, reason: String) {
        if !matches!(self.phase, Phase::Finished | Phase::Failed(_)) {
            self.phase = Phase::Failed(reason);
        }
    }

    /// Parses, validates and places an injection request (the `inject` queryable's JSON); the
    /// reply says where it landed or why not.
    pub fn handle_inject(
        &mut self,
        dt: f64,
        payload: &[u8],
    ) -> (InjectReply, Option<ScheduledEvent>) {
        let (at, event) = match parse_inject(payload, dt) {
            Ok(request) => request,
            Err(refused) => return (refused, None),
        };
        match self.inject(at, event) {
            Ok(step) => (
                InjectReply::accepted(step, dt),
                Some(ScheduledEvent { step, event }),
            ),
            Err(e) => {
                let kind = match e {
                    InjectError::Past { .. } => "past",
                    InjectError::AfterEnd { .. } => "after_end",
                    InjectError::NotRunning(_) => "not_running",
                };
                (InjectReply::refused(kind, e.to_string()), None)
            }
        }
    }

    /// Places an event in the log at `at`, or at the first step not yet granted; returns its step.
    pub fn inject(&mut self, at: Option<u64>, event: Event) -> Result<u64, InjectError> {
        match self.phase {
            Phase::Finished => return Err(InjectError::NotRunning("finished")),
            Phase::Failed(_) => return Err(InjectError::NotRunning("failed")),
            _ => {}
        }
        let steps = self.config.run.steps;
        let step = at.unwrap_or(self.granted);
        if step < self.granted {
            return Err(InjectError::Past {
                requested: step,
                granted: self.granted,
            });
        }
        if step >= steps {
            return Err(InjectError::AfterEnd {
                requested: step,
                steps,
            });
        }
        self.log.push(ScheduledEvent { step, event });
        self.grant_pending = true;
        Ok(step)
    }

    /// Moves a paced run's clock to `now_ms`: the horizon may reach the steps that the wall
    /// time since the run began (or went back to a checkpoint) allows.
    pub fn pace(&mut self, now_ms: u64) {
        if let (Some(rate), Some((origin_ms, origin_step))) =
            (self.config.steps_per_ms, self.pace_origin)
        {
            let steps = (now_ms.saturating_sub(origin_ms) as f64 * rate) as u64;
            self.pace_limit = Some(origin_step.saturating_add(steps));
        }
    }

    /// The horizon the participants' progress allows now.
    fn horizon(&self) -> u64 {
        let active = self.members.values().filter(|m| !m.progress.finished);
        let slowest = active
            .clone()
            .map(|m| m.progress.next_step)
            .min()
            .unwrap_or(self.config.run.steps);
        let mut h = slowest
            .saturating_add(self.config.run.window)
            .min(self.config.run.steps);
        for m in active.filter(|m| m.blocking) {
            h = h.min(m.progress.request.unwrap_or(m.progress.next_step));
        }
        if let Some(cut) = self.cut {
            h = h.min(cut);
        }
        if self.config.steps_per_ms.is_some() {
            h = h.min(self.pace_limit.unwrap_or(0));
        }
        h.max(self.granted)
    }

    /// What to publish now, if anything: a grant when the horizon moved or events are waiting,
    /// a restore when one begins, the end of the run, or its failure (each once).
    pub fn poll(&mut self) -> Option<MasterMessage> {
        match &self.phase {
            Phase::Barrier | Phase::Recovering | Phase::Finished => None,
            Phase::Restoring => None,
            Phase::Failed(reason) => Some(MasterMessage::Abort(reason.clone())),
            Phase::Running if self.members.values().all(|m| m.progress.finished) => {
                self.phase = Phase::Finished;
                Some(MasterMessage::Finished(self.reports()))
            }
            Phase::Running => {
                let h = self.horizon();
                if h == self.granted && !self.grant_pending {
                    return None;
                }
                self.granted = h;
                self.grant_pending = false;
                let first_event = self.delivered as u64;
                let events = self.log[self.delivered..].to_vec();
                self.delivered = self.log.len();
                Some(MasterMessage::Grant {
                    horizon: h,
                    first_event,
                    events,
                })
            }
        }
    }

    /// What to repeat while the run waits (at the barrier, for replacements, for a restore), so
    /// that late subscribers and supervisors hear it.
    pub fn waiting_message(&self) -> Option<MasterMessage> {
        match self.phase {
            Phase::Barrier => Some(MasterMessage::Barrier),
            Phase::Recovering => Some(MasterMessage::Recovering(self.lost())),
            Phase::Restoring => self
                .restoring
                .clone()
                .map(|r| MasterMessage::Restore(Box::new(r))),
            _ => None,
        }
    }

    /// The participants' latest reports, by name.
    pub fn reports(&self) -> Vec<Report> {
        self.members
            .iter()
            .map(|(n, m)| Report {
                name: n.clone(),
                role: m.role,
                progress: Progress {
                    rejected: m.progress.rejected + m.rejected_by_replaced,
                    ..m.progress.clone()
                },
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use skidsim_model::terrain::Friction;

    fn master(window: u64) -> TimeMaster {
        let run = RunConfig {
            scenario_toml: String::new(),
            events: vec![],
            steps: 100,
            window,
            force_from: None,
            checkpoint_every: 0,
        };
        TimeMaster::new(MasterConfig {
            run,
            expected: vec![
                ("plant".into(), Role::Plant),
                ("fed".into(), Role::Federate),
            ],
            heartbeat_timeout_ms: 1000,
            stall_timeout_ms: 0,
            recovery_timeout_ms: 5000,
            steps_per_ms: None,
        })
    }

    fn assert_ready(m: &mut TimeMaster, name: &str, epoch: u64, now_ms: u64) {
        let reply = m.ready(name, epoch, now_ms);
        assert!(matches!(reply, ReadyReply::Ready(_)), "{name}: {reply:?}");
    }

    fn progress(next_step: u64, request: Option<u64>, finished: bool) -> Progress {
        Progress {
            next_step,
            request,
            finished,
            rejected: 0,
            digest: None,
            conflict: None,
        }
    }

    fn start(m: &mut TimeMaster, fed_blocking: bool) {
        assert!(matches!(
            m.join("plant", PROTOCOL_VERSION, Role::Plant, false, 1, 0),
            JoinReply::Accepted(_)
        ));
        assert!(matches!(
            m.join("fed", PROTOCOL_VERSION, Role::Federate, fed_blocking, 2, 0),
            JoinReply::Accepted(_)
        ));
        assert_ready(m, "plant", 0, 0);
        assert_eq!(m.poll(), None, "no grant before everyone is ready");
        assert_ready(m, "fed", 0, 0);
        assert_eq!(*m.phase(), Phase::Running);
    }

    #[test]
    fn refuses_other_protocol_versions_strangers_and_wrong_roles() {
        let mut m = master(10);
        let JoinReply::Refused(why) =
            m.join("plant", PROTOCOL_VERSION + 1, Role::Plant, false, 1, 0)
        else {
            panic!()
        };
        assert!(
            why.contains(&format!("{}", PROTOCOL_VERSION + 1))
                && why.contains(&format!("{PROTOCOL_VERSION}")),
            "{why}"
        );
        assert!(matches!(
            m.join("mallory", PROTOCOL_VERSION, Role::Plant, false, 1, 0),
            JoinReply::Refused(_)
        ));
        assert!(matches!(
            m.join("plant", PROTOCOL_VERSION, Role::Controller, false, 1, 0),
            JoinReply::Refused(_)
        ));
        assert!(
            matches!(m.ready("plant", 0, 0), ReadyReply::Refused(_)),
            "ready before join"
        );
    }

    #[test]
    fn a_name_is_held_by_the_instance_that_joined_it_and_keys_come_once_all_joined() {
        let mut m = master(10);
        let JoinReply::Accepted(first) =
            m.join("plant", PROTOCOL_VERSION, Role::Plant, false, 1, 0)
        else {
            panic!()
        };
        let JoinReply::Refused(why) = m.join("plant", PROTOCOL_VERSION, Role::Plant, false, 9, 0)
        else {
            panic!("a second instance took the name")
        };
        assert!(why.contains("already joined"), "{why}");
        let JoinReply::Accepted(again) =
            m.join("plant", PROTOCOL_VERSION, Role::Plant, false, 1, 0)
        else {
            panic!("a repeated join of the same instance")
        };
        assert_eq!(
            again.key, first.key,
            "a repeated join keeps the instance's key"
        );
        let ReadyReply::NotYet(why) = m.ready("plant", 0, 0) else {
            panic!()
        };
        assert!(why.contains("`fed`"), "{why}");
        let JoinReply::Accepted(fed) = m.join("fed", PROTOCOL_VERSION, Role::Federate, false, 2, 0)
        else {
            panic!()
        };
        assert_ne!(fed.key, first.key);
        assert_eq!(fed.master_key, first.master_key);
        let ReadyReply::Ready(keys) = m.ready("plant", 0, 0) else {
            panic!()
        };
        let plant = keys.iter().find(|k| k.name == "plant").unwrap();
        assert_eq!((plant.instance, plant.key), (1, first.key));
        assert_eq!(m.sender_key("fed").unwrap().0, 2);
    }

    #[test]
    fn a_paced_run_grants_no_further_than_the_wall_clock_allows() {
        let mut m = master(50);
        m.config.steps_per_ms = Some(0.5);
        start(&mut m, false);
        // The run began at the caller's 0 ms: nothing may be computed yet.
        assert!(matches!(
            m.poll(),
            Some(MasterMessage::Grant { horizon: 0, .. })
        ));
        m.pace(20);
        assert!(matches!(
            m.poll(),
            Some(MasterMessage::Grant { horizon: 10, .. })
        ));
        m.pace(21);
        assert_eq!(m.poll(), None, "half a step later, nothing new");
        m.pace(1000);
        assert!(
            matches!(m.poll(), Some(MasterMessage::Grant { horizon: 50, .. })),
            "the window still holds"
        );
    }

    #[test]
    fn grants_run_a_window_ahead_of_the_slowest() {
        let mut m = master(10);
        start(&mut m, false);
        assert!(matches!(
            m.poll(),
            Some(MasterMessage::Grant { horizon: 10, .. })
        ));
        assert_eq!(m.poll(), None, "nothing new");
        m.progress("plant", 0, progress(7, None, false), 1);
        assert_eq!(m.poll(), None, "the federate at 0 holds the horizon");
        m.progress("fed", 0, progress(5, None, false), 1);
        assert!(matches!(
            m.poll(),
            Some(MasterMessage::Grant { horizon: 15, .. })
        ));
        m.progress("plant", 0, progress(100, None, true), 2);
        m.progress("fed", 0, progress(98, None, false), 2);
        assert!(
            matches!(m.poll(), Some(MasterMessage::Grant { horizon: 100, .. })),
            "capped at the run's end"
        );
        m.progress("fed", 0, progress(100, None, true), 3);
        assert!(matches!(m.poll(), Some(MasterMessage::Finished(r)) if r.len() == 2));
        assert_eq!(*m.phase(), Phase::Finished);
    }

    #[test]
    fn a_blocking_participant_holds_the_horizon_at_its_request() {
        let mut m = master(50);
        start(&mut m, true);
        assert!(
            matches!(m.poll(), Some(MasterMessage::Grant { horizon: 0, .. })),
            "no request yet: hold at its step"
        );
        m.progress("fed", 0, progress(0, Some(40), false), 1);
        assert!(matches!(
            m.poll(),
            Some(MasterMessage::Grant { horizon: 40, .. })
        ));
        assert!(matches!(
            m.inject(Some(39), Event::Terrain(Friction::new(0.6, 0.4))),
            Err(InjectError::Past { .. })
        ));
        assert_eq!(
            m.inject(None, Event::Terrain(Friction::new(0.6, 0.4))),
            Ok(40)
        );
        let Some(MasterMessage::Grant {
            horizon: 40,
            first_event: 0,
            events,
        }) = m.poll()
        else {
            panic!()
        };
        assert_eq!(
            events,
            vec![ScheduledEvent {
                step: 40,
                event: Event::Terrain(Friction::new(0.6, 0.4))
            }]
        );
        assert!(matches!(
            m.inject(Some(100), Event::Disturbance([0.0; 3])),
            Err(InjectError::AfterEnd { .. })
        ));
    }

    #[test]
    fn vanishing_or_hanging_fails_the_run_naming_the_participant() {
        let mut m = master(10);
        start(&mut m, false);
        m.progress("plant", 0, progress(3, None, false), 500);
        m.progress("fed", 0, progress(3, None, false), 1400);
        m.check_timeouts(1400);
        assert_eq!(*m.phase(), Phase::Running);
        m.check_timeouts(1600);
        let Phase::Failed(why) = m.phase().clone() else {
            panic!()
        };
        assert!(why.contains("plant") && why.contains("step 3"), "{why}");
        assert!(matches!(m.poll(), Some(MasterMessage::Abort(_))));

        let mut m = master(10);
        start(&mut m, false);
        m.progress("fed", 0, progress(9, None, false), 1);
        m.vanished("fed", 2, 10);
        let Phase::Failed(why) = m.phase().clone() else {
            panic!()
        };
        assert!(why.contains("fed") && why.contains("step 9"), "{why}");
    }

    fn checkpointing_master(every: u64) -> TimeMaster {
        let mut m = master(50);
        m.config.run.checkpoint_every = every;
        m.cut = Some(0);
        m
    }

    fn snapshot_all(m: &mut TimeMaster, step: u64) {
        assert_eq!(m.checkpoint("plant", m.epoch(), step, vec![1]), Ok(None));
        let done = m.checkpoint("fed", m.epoch(), step, vec![2]).unwrap();
        assert_eq!(done.map(|c| c.step), Some(step), "complete");
    }

    #[test]
    fn the_horizon_stops_at_a_checkpoint_until_every_snapshot_is_in() {
        let mut m = checkpointing_master(20);
        start(&mut m, false);
        assert!(matches!(
            m.poll(),
            Some(MasterMessage::Grant { horizon: 0, .. })
        ));
        assert!(
            m.checkpoint("plant", 0, 5, vec![]).is_err(),
            "not the checkpoint being taken"
        );
        assert!(m.checkpoint("plant", 1, 0, vec![]).is_err(), "other epoch");
        snapshot_all(&mut m, 0);
        assert!(matches!(
            m.poll(),
            Some(MasterMessage::Grant { horizon: 20, .. })
        ));
        m.progress("plant", 0, progress(20, None, false), 1);
        m.progress("fed", 0, progress(20, None, false), 1);
        assert_eq!(m.poll(), None, "held at the checkpoint of step 20");
        snapshot_all(&mut m, 20);
        assert!(matches!(
            m.poll(),
            Some(MasterMessage::Grant { horizon: 40, .. })
        ));
        let saved = m.saved_run().unwrap();
        assert_eq!(saved.checkpoint.step, 20);
        assert_eq!(saved.checkpoint.snapshots["fed"], vec![2]);
    }

    #[test]
    fn a_lost_participant_is_replaced_and_everyone_restores_the_last_checkpoint() {
        let mut m = checkpointing_master(20);
        start(&mut m, false);
        m.poll();
        snapshot_all(&mut m, 0);
        m.poll();
        m.progress("plant", 0, progress(20, None, false), 1);
        m.progress("fed", 0, progress(20, None, false), 1);
        snapshot_all(&mut m, 20);
        m.poll();
        m.progress("plant", 0, progress(31, None, false), 2);
        m.vanished("plant", 99, 3);
        assert_eq!(*m.phase(), Phase::Running, "another instance's token");
        m.vanished("plant", 1, 3);
        assert_eq!(*m.phase(), Phase::Recovering);
        assert_eq!(m.poll(), None, "no grants while recovering");
        let Some(MasterMessage::Recovering(lost)) = m.waiting_message() else {
            panic!()
        };
        assert_eq!(lost[0].name, "plant");
        assert!(lost[0].why.contains("step 31"), "{}", lost[0].why);
        assert!(matches!(
            m.join("fed", PROTOCOL_VERSION, Role::Federate, false, 7, 4),
            JoinReply::Refused(_)
        ));
        assert!(matches!(
            m.join("plant", PROTOCOL_VERSION, Role::Plant, false, 3, 5),
            JoinReply::Accepted(_)
        ));
        assert_eq!(*m.phase(), Phase::Restoring);
        let Some(MasterMessage::Restore(point)) = m.waiting_message() else {
            panic!()
        };
        assert_eq!((point.epoch, point.step), (1, 20));
        assert_eq!(point.snapshot_of("plant"), Some(&[1u8][..]));
        assert_eq!(point.instance_of("plant"), Some(3));
        assert!(
            matches!(m.ready("plant", 0, 6), ReadyReply::NotYet(_)),
            "ready of the old epoch"
        );
        assert_ready(&mut m, "plant", 1, 6);
        assert_ready(&mut m, "fed", 1, 6);
        assert_eq!(*m.phase(), Phase::Running);
        assert!(matches!(
            m.poll(),
            Some(MasterMessage::Grant { horizon: 40, .. })
        ));
        assert_eq!(m.restores(), 1);
    }

    /// A run past its checkpoint of step 0 whose plant vanished at 3 ms and was replaced at
    /// 5 ms (instance 3): restoring in epoch 1, everyone last heard at 5 ms.
    fn restoring() -> TimeMaster {
        let mut m = checkpointing_master(20);
        start(&mut m, false);
        m.poll();
        snapshot_all(&mut m, 0);
        m.progress("plant", 0, progress(7, None, false), 2);
        m.progress("fed", 0, progress(7, None, false), 2);
        m.vanished("plant", 1, 3);
        m.join("plant", PROTOCOL_VERSION, Role::Plant, false, 3, 5);
        assert_eq!((m.phase().clone(), m.epoch()), (Phase::Restoring, 1));
        m
    }

    fn lost_names(m: &TimeMaster) -> Vec<String> {
        m.lost().into_iter().map(|l| l.name).collect()
    }

    #[test]
    fn a_participant_hung_while_restoring_is_lost_and_replaced() {
        let mut m = restoring();
        m.progress("plant", 1, progress(0, None, false), 600);
        m.progress("plant", 1, progress(0, None, false), 1000);
        m.check_timeouts(1005);
        assert_eq!(*m.phase(), Phase::Restoring, "fed silent for 1000 ms only");
        m.check_timeouts(1006);
        assert_eq!(*m.phase(), Phase::Recovering);
        assert_eq!(lost_names(&m), ["fed"], "the plant was heard");
        let why = &m.lost()[0].why;
        assert!(
            why.contains("hung: no heartbeat for 1001 ms while restoring")
                && why.contains("step 0"),
            "{why}"
        );
        assert!(matches!(
            m.waiting_message(),
            Some(MasterMessage::Recovering(_))
        ));
        assert!(matches!(
            m.join("fed", PROTOCOL_VERSION, Role::Federate, false, 8, 1100),
            JoinReply::Accepted(_)
        ));
        assert_eq!((m.phase().clone(), m.epoch()), (Phase::Restoring, 2));
        let Some(MasterMessage::Restore(point)) = m.waiting_message() else {
            panic!()
        };
        assert_eq!(point.instance_of("fed"), Some(8));
        assert_ready(&mut m, "plant", 2, 1200);
        assert_ready(&mut m, "fed", 2, 1200);
        assert_eq!(*m.phase(), Phase::Running);
        assert_eq!(m.restores(), 2);
    }

    #[test]
    fn while_restoring_a_heartbeat_of_the_old_epoch_keeps_its_sender_in_but_moves_nothing() {
        let mut m = restoring();
        for now in [900, 1800, 2700] {
            m.progress("plant", 1, progress(0, None, false), now);
            // Still computing the steps of epoch 0: it has not read the restore yet.
            m.progress("fed", 0, progress(12, None, false), now);
            m.check_timeouts(now + 999);
        }
        assert_eq!(*m.phase(), Phase::Restoring);
        let fed = m.reports().into_iter().find(|r| r.name == "fed").unwrap();
        assert_eq!(
            fed.progress.next_step, 0,
            "the old epoch's step is not taken"
        );
        m.progress("plant", 1, progress(0, None, false), 3000);
        m.progress("fed", 2, progress(0, None, false), 3000);
        m.check_timeouts(3701);
        assert_eq!(
            lost_names(&m),
            ["fed"],
            "a report of an epoch to come is no heartbeat"
        );

        // Heard but never ready again: the recovery timeout (5 000 ms from the restore) ends it.
        let mut m = restoring();
        for now in (500..=5000).step_by(500) {
            m.progress("plant", 1, progress(0, None, false), now);
            m.progress("fed", 0, progress(12, None, false), now);
            m.check_timeouts(now);
        }
        assert_eq!(*m.phase(), Phase::Restoring);
        m.progress("plant", 1, progress(0, None, false), 5006);
        m.progress("fed", 0, progress(12, None, false), 5006);
        m.check_timeouts(5006);
        let Phase::Failed(why) = m.phase().clone() else {
            panic!("{:?}", m.phase())
        };
        assert!(why.contains("did not become ready again"), "{why}");
    }

    #[test]
    fn while_a_replacement_is_awaited_nobody_is_hung_and_the_restore_starts_the_clocks_again() {
        let mut m = checkpointing_master(20);
        start(&mut m, false);
        m.poll();
        snapshot_all(&mut m, 0);
        m.progress("fed", 0, progress(7, None, false), 2);
        m.vanished("plant", 1, 3);
        // The federate is silent from 2 ms on; the plant's replacement comes at 3 000 ms.
        m.check_timeouts(2999);
        assert_eq!(
            lost_names(&m),
            ["plant"],
            "nobody else is judged while recovering"
        );
        m.join("plant", PROTOCOL_VERSION, Role::Plant, false, 3, 3000);
        assert_eq!(*m.phase(), Phase::Restoring);
        m.progress("plant", 1, progress(0, None, false), 3900);
        m.check_timeouts(4000);
        assert_eq!(
            *m.phase(),
            Phase::Restoring,
            "1000 ms since the restore began"
        );
        m.check_timeouts(4001);
        assert_eq!(lost_names(&m), ["fed"]);
    }

    #[test]
    fn a_conflict_reported_by_a_participant_fails_the_run_naming_it() {
        let mut m = master(10);
        start(&mut m, false);
        let mut p = progress(5, None, false);
        p.conflict = Some("two different samples of step 7 on state".into());
        m.progress("fed", 0, p, 1);
        let Phase::Failed(why) = m.phase().clone() else {
            panic!("{:?}", m.phase())
        };
        assert!(
            why.contains("`fed`") && why.contains("step 7 on state"),
            "{why}"
        );
        assert!(matches!(m.poll(), Some(MasterMessage::Abort(_))));
    }

    #[test]
    fn rejections_of_a_replaced_instance_stay_counted() {
        let mut m = checkpointing_master(20);
        start(&mut m, false);
        m.poll();
        snapshot_all(&mut m, 0);
        let mut p = progress(5, None, false);
        p.rejected = 7;
        m.progress("plant", 0, p, 1);
        m.vanished("plant", 1, 2);
        m.join("plant", PROTOCOL_VERSION, Role::Plant, false, 3, 3);
        assert_ready(&mut m, "plant", 1, 4);
        assert_ready(&mut m, "fed", 1, 4);
        let mut p = progress(6, None, false);
        p.rejected = 2;
        m.progress("plant", 1, p, 5);
        let plant = m.reports().into_iter().find(|r| r.name == "plant").unwrap();
        assert_eq!(
            plant.progress.rejected, 9,
            "7 before the restart and 2 after"
        );
    }

    #[test]
    fn no_replacement_in_time_or_no_checkpoint_fails_the_run() {
        let mut m = checkpointing_master(20);
        start(&mut m, false);
        m.poll();
        snapshot_all(&mut m, 0);
        m.progress("fed", 0, progress(4, None, false), 1100);
        m.check_timeouts(1200);
        assert_eq!(*m.phase(), Phase::Recovering, "plant hung");
        assert!(m.lost()[0].why.contains("hung"));
        m.check_timeouts(1200 + 5001);
        let Phase::Failed(why) = m.phase().clone() else {
            panic!()
        };
        assert!(
            why.contains("plant") && why.contains("checkpoint is at step 0"),
            "{why}"
        );

        let mut m = checkpointing_master(20);
        start(&mut m, false);
        m.vanished("plant", 1, 1);
        assert!(
            matches!(m.phase(), Phase::Failed(_)),
            "before the first checkpoint is complete"
        );
    }

    #[test]
    fn a_resumed_run_restores_its_checkpoint_after_the_barrier() {
        let mut m = checkpointing_master(20);
        start(&mut m, false);
        m.poll();
        snapshot_all(&mut m, 0);
        m.poll();
        m.inject(Some(30), Event::Disturbance([1.0, 0.0, 0.0]))
            .unwrap();
        let saved = m.saved_run().unwrap();
        let mut r = TimeMaster::resume(m.config.clone(), saved);
        start_epoch(&mut r);
        let Some(MasterMessage::Restore(point)) = r.waiting_message() else {
            panic!("{:?}", r.phase())
        };
        assert_eq!((point.epoch, point.step), (1, 0));
        assert_eq!(point.events.len(), 1, "the injected event is kept");
    }

    fn start_epoch(m: &mut TimeMaster) {
        m.join("plant", PROTOCOL_VERSION, Role::Plant, false, 1, 0);
        m.join("fed", PROTOCOL_VERSION, Role::Federate, false, 2, 0);
        let epoch = m.epoch();
        assert_ready(m, "plant", epoch, 0);
        assert_ready(m, "fed", epoch, 0);
    }

    /// A master with checkpoints every 10 steps and a stall timeout of 500 ms, running.
    fn stalling() -> TimeMaster {
        let mut m = master(5);
        m.config.run.checkpoint_every = 10;
        m.config.stall_timeout_ms = 500;
        m.cut = Some(0);
        start(&mut m, false);
        m
    }

    /// Both participants snapshot step `step` at `now_ms`.
    fn checkpoint_at(m: &mut TimeMaster, step: u64, now_ms: u64) {
        for name in ["plant", "fed"] {
            m.progress(name, m.epoch(), progress(step, None, false), now_ms);
            m.checkpoint(name, m.epoch(), step, vec![1]).unwrap();
        }
    }

    /// Everyone ready again after a restore, at `now_ms`.
    fn ready_again(m: &mut TimeMaster, now_ms: u64) {
        assert_eq!(*m.phase(), Phase::Restoring);
        let epoch = m.epoch();
        assert_ready(m, "plant", epoch, now_ms);
        assert_ready(m, "fed", epoch, now_ms);
        assert_eq!(*m.phase(), Phase::Running);
    }

    #[test]
    fn a_run_without_progress_goes_back_to_its_checkpoint_and_fails_if_it_stalls_there_again() {
        let mut m = stalling();
        checkpoint_at(&mut m, 0, 0);
        checkpoint_at(&mut m, 10, 100);
        // The plant is at 13, the federate waits at 12 (its sample of 12 was lost): heartbeats
        // go on, no step advances.
        m.progress("plant", 0, progress(13, None, false), 200);
        m.progress("fed", 0, progress(12, None, false), 200);
        for now in (250..=700).step_by(50) {
            m.progress("plant", 0, progress(13, None, false), now);
            m.progress("fed", 0, progress(12, None, false), now);
            m.check_timeouts(now);
            assert_eq!(*m.phase(), Phase::Running, "at {now} ms");
        }
        m.check_timeouts(701);
        assert_eq!(m.stalls(), 1);
        assert_eq!(m.epoch(), 1, "a new epoch");
        assert_eq!(m.granted(), 10, "back to the checkpoint of step 10");
        ready_again(&mut m, 710);

        // Stalled again at step 12: no lost sample, but a step that cannot be computed.
        m.progress("plant", 1, progress(13, None, false), 720);
        m.progress("fed", 1, progress(12, None, false), 720);
        assert!(matches!(
            m.poll(),
            Some(MasterMessage::Grant { horizon: 17, .. })
        ));
        m.progress("plant", 1, progress(13, None, false), 1300);
        m.progress("fed", 1, progress(12, None, false), 1300);
        m.check_timeouts(1300);
        let Phase::Failed(why) = m.phase() else {
            panic!("{:?}", m.phase())
        };
        assert!(
            why.contains("stalled twice at step 12")
                && why.contains("`fed` waits for its inputs of step 12")
                && why.contains("`plant` at step 13"),
            "{why}"
        );
    }

    #[test]
    fn steps_that_advance_are_no_stall_and_a_stall_at_another_step_is_recovered_again() {
        let mut m = stalling();
        checkpoint_at(&mut m, 0, 0);
        for (i, now) in (100..3000).step_by(100).enumerate() {
            let step = 1 + (i as u64) % 9;
            m.progress("plant", 0, progress(step, None, false), now);
            m.progress("fed", 0, progress(step, None, false), now);
            m.check_timeouts(now);
        }
        assert_eq!((m.stalls(), m.epoch()), (0, 0), "{:?}", m.phase());
        m.progress("plant", 0, progress(2, None, false), 3600);
        m.progress("fed", 0, progress(2, None, false), 3600);
        m.check_timeouts(3600);
        assert_eq!((m.stalls(), m.epoch()), (1, 1));
        ready_again(&mut m, 3600);
        m.progress("plant", 1, progress(5, None, false), 3700);
        m.progress("fed", 1, progress(4, None, false), 3700);
        m.progress("plant", 1, progress(5, None, false), 4300);
        m.progress("fed", 1, progress(4, None, false), 4300);
        m.check_timeouts(4300);
        assert_eq!((m.stalls(), m.epoch()), (2, 2), "{:?}", m.phase());
    }

    #[test]
    fn a_stall_before_the_first_checkpoint_fails_the_run() {
        let mut m = stalling();
        m.progress("plant", 0, progress(0, None, false), 601);
        m.progress("fed", 0, progress(0, None, false), 601);
        m.check_timeouts(601);
        let Phase::Failed(why) = m.phase() else {
            panic!("{:?}", m.phase())
        };
        assert!(why.contains("before its first checkpoint"), "{why}");
    }

    #[test]
    fn a_run_with_a_silent_participant_is_no_stall_but_a_hang() {
        let mut m = stalling();
        m.config.heartbeat_timeout_ms = 2000;
        checkpoint_at(&mut m, 0, 0);
        m.progress("plant", 0, progress(3, None, false), 100);
        m.progress("fed", 0, progress(3, None, false), 100);
        // The federate stops (paused): only the plant's heartbeats go on.
        for now in (150..=2000).step_by(50) {
            m.progress("plant", 0, progress(3, None, false), now);
            m.check_timeouts(now);
        }
        assert_eq!((m.stalls(), m.epoch()), (0, 0), "{:?}", m.phase());
        m.check_timeouts(2200);
        assert_eq!(*m.phase(), Phase::Recovering, "lost as hung, not stalled");
        assert_eq!(m.stalls(), 0);
    }
}
