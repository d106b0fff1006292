//! The time-master as a pure state machine: joins, the readiness barrier, conservative grants,
//! progress and heartbeats, the event log, end of run. The `time-master` service feeds it what
//! arrives over Zenoh and publishes what it returns; time is passed in, never read.
//!
//! Grants follow HELICS's conservative time request/grant: the horizon is the lowest step any
//! blocking participant asked for, and never more than `window` steps beyond the slowest
//! participant, so buffers stay bounded and injected events have a place to land.

use std::collections::BTreeMap;

use skidsim_model::events::{Event, ScheduledEvent};

use crate::wire::{JoinReply, MasterMessage, Progress, Report, Role, RunConfig, PROTOCOL_VERSION};

/// Where the run is.
#[derive(Clone, Debug, PartialEq)]
pub enum Phase {
    /// Waiting for every expected participant to join and be ready.
    Barrier,
    Running,
    Finished,
    Failed(String),
}

#[derive(Clone, Debug)]
struct Member {
    role: Role,
    joined: bool,
    blocking: bool,
    ready: bool,
    progress: Progress,
    /// When it was last heard from, in the caller's milliseconds.
    last_heard_ms: u64,
}

/// The master's configuration.
#[derive(Clone, Debug)]
pub struct MasterConfig {
    pub run: RunConfig,
    /// Every participant the run needs, by name.
    pub expected: Vec<(String, Role)>,
    /// A participant not heard from for this long has hung.
    pub heartbeat_timeout_ms: u64,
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
                    progress: Progress {
                        next_step: 0,
                        request: None,
                        finished: false,
                        rejected: 0,
                        digest: None,
                    },
                    last_heard_ms: 0,
                };
                (name.clone(), member)
            })
            .collect();
        let log = config.run.events.clone();
        let delivered = log.len();
        TimeMaster {
            config,
            members,
            phase: Phase::Barrier,
            granted: 0,
            log,
            delivered,
            grant_pending: false,
        }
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

    /// The run's event log so far.
    pub fn event_log(&self) -> &[ScheduledEvent] {
        &self.log
    }

    /// A participant asks to join.
    pub fn join(
        &mut self,
        name: &str,
        protocol: u32,
        role: Role,
        blocking: bool,
        now_ms: u64,
    ) -> JoinReply {
        if protocol != PROTOCOL_VERSION {
            return JoinReply::Refused(format!(
                "protocol version {protocol} of `{name}` is incompatible with the time-master's version {PROTOCOL_VERSION}"
            ));
        }
        if self.phase != Phase::Barrier {
            return JoinReply::Refused(format!(
                "`{name}` cannot join: the run has already started"
            ));
        }
        let Some(member) = self.members.get_mut(name) else {
            let expected: Vec<&str> = self.members.keys().map(String::as_str).collect();
            return JoinReply::Refused(format!(
                "`{name}` is not a participant of this run (expected: {})",
                expected.join(", ")
            ));
        };
        if member.role != role {
            return JoinReply::Refused(format!(
                "`{name}` joins as {}, the run expects it as {}",
                role.name(),
                member.role.name()
            ));
        }
        member.joined = true;
        member.blocking = blocking;
        member.last_heard_ms = now_ms;
        JoinReply::Accepted(self.config.run.clone())
    }

    /// A participant has heard every input it needs; returns an error text for an unknown one.
    pub fn ready(&mut self, name: &str, now_ms: u64) -> Result<(), String> {
        let member = self
            .members
            .get_mut(name)
            .filter(|m| m.joined)
            .ok_or_else(|| format!("`{name}` has not joined"))?;
        member.ready = true;
        member.last_heard_ms = now_ms;
        if self.phase == Phase::Barrier && self.members.values().all(|m| m.ready) {
            self.phase = Phase::Running;
            self.grant_pending = true;
        }
        Ok(())
    }

    /// A progress report (also the heartbeat); reports of unknown participants are ignored.
    pub fn progress(&mut self, name: &str, progress: Progress, now_ms: u64) {
        if let Some(member) = self.members.get_mut(name).filter(|m| m.joined) {
            member.progress = progress;
            member.last_heard_ms = now_ms;
        }
    }

    /// A participant's liveliness token disappeared.
    pub fn vanished(&mut self, name: &str) {
        let Some(member) = self.members.get(name) else {
            return;
        };
        let running = matches!(self.phase, Phase::Barrier | Phase::Running);
        if running && member.joined && !member.progress.finished {
            self.phase = Phase::Failed(format!(
                "`{name}` vanished at step {}",
                member.progress.next_step
            ));
        }
    }

    /// Fails the run if a participant has not been heard from within the heartbeat timeout.
    pub fn check_heartbeats(&mut self, now_ms: u64) {
        if self.phase != Phase::Running {
            return;
        }
        let timeout = self.config.heartbeat_timeout_ms;
        if let Some((name, m)) = self
            .members
            .iter()
            .find(|(_, m)| !m.progress.finished && now_ms.saturating_sub(m.last_heard_ms) > timeout)
        {
            self.phase = Phase::Failed(format!(
                "`{name}` hung: no heartbeat for {} ms (last step {})",
                now_ms - m.last_heard_ms,
                m.progress.next_step
            ));
        }
    }

    /// Fails the run for a reason found outside the state machine.
    pub fn fail(&mut self, reason: String) {
        if !matches!(self.phase, Phase::Finished | Phase::Failed(_)) {
            self.phase = Phase::Failed(reason);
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
        h.max(self.granted)
    }

    /// What to publish now, if anything: a grant when the horizon moved or events are waiting,
    /// the end of the run, or its failure (each once).
    pub fn poll(&mut self) -> Option<MasterMessage> {
        match &self.phase {
            Phase::Barrier => None,
            Phase::Failed(reason) => Some(MasterMessage::Abort(reason.clone())),
            Phase::Finished => None,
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

    /// The participants' latest reports, by name.
    pub fn reports(&self) -> Vec<Report> {
        self.members
            .iter()
            .map(|(n, m)| Report {
                name: n.clone(),
                role: m.role,
                progress: m.progress.clone(),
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
        };
        TimeMaster::new(MasterConfig {
            run,
            expected: vec![
                ("plant".into(), Role::Plant),
                ("fed".into(), Role::Federate),
            ],
            heartbeat_timeout_ms: 1000,
        })
    }

    fn progress(next_step: u64, request: Option<u64>, finished: bool) -> Progress {
        Progress {
            next_step,
            request,
            finished,
            rejected: 0,
            digest: None,
        }
    }

    fn start(m: &mut TimeMaster, fed_blocking: bool) {
        assert!(matches!(
            m.join("plant", PROTOCOL_VERSION, Role::Plant, false, 0),
            JoinReply::Accepted(_)
        ));
        assert!(matches!(
            m.join("fed", PROTOCOL_VERSION, Role::Federate, fed_blocking, 0),
            JoinReply::Accepted(_)
        ));
        m.ready("plant", 0).unwrap();
        assert_eq!(m.poll(), None, "no grant before everyone is ready");
        m.ready("fed", 0).unwrap();
        assert_eq!(*m.phase(), Phase::Running);
    }

    #[test]
    fn refuses_other_protocol_versions_strangers_and_wrong_roles() {
        let mut m = master(10);
        let JoinReply::Refused(why) = m.join("plant", PROTOCOL_VERSION + 1, Role::Plant, false, 0)
        else {
            panic!()
        };
        assert!(
            why.contains(&format!("{}", PROTOCOL_VERSION + 1))
                && why.contains(&format!("{PROTOCOL_VERSION}")),
            "{why}"
        );
        assert!(matches!(
            m.join("mallory", PROTOCOL_VERSION, Role::Plant, false, 0),
            JoinReply::Refused(_)
        ));
        assert!(matches!(
            m.join("plant", PROTOCOL_VERSION, Role::Controller, false, 0),
            JoinReply::Refused(_)
        ));
        assert!(m.ready("plant", 0).is_err(), "ready before join");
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
        m.progress("plant", progress(7, None, false), 1);
        assert_eq!(m.poll(), None, "the federate at 0 holds the horizon");
        m.progress("fed", progress(5, None, false), 1);
        assert!(matches!(
            m.poll(),
            Some(MasterMessage::Grant { horizon: 15, .. })
        ));
        m.progress("plant", progress(100, None, true), 2);
        m.progress("fed", progress(98, None, false), 2);
        assert!(
            matches!(m.poll(), Some(MasterMessage::Grant { horizon: 100, .. })),
            "capped at the run's end"
        );
        m.progress("fed", progress(100, None, true), 3);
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
        m.progress("fed", progress(0, Some(40), false), 1);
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
        m.progress("plant", progress(3, None, false), 500);
        m.progress("fed", progress(3, None, false), 1400);
        m.check_heartbeats(1400);
        assert_eq!(*m.phase(), Phase::Running);
        m.check_heartbeats(1600);
        let Phase::Failed(why) = m.phase().clone() else {
            panic!()
        };
        assert!(why.contains("plant") && why.contains("step 3"), "{why}");
        assert!(matches!(m.poll(), Some(MasterMessage::Abort(_))));

        let mut m = master(10);
        start(&mut m, false);
        m.progress("fed", progress(9, None, false), 1);
        m.vanished("fed");
        let Phase::Failed(why) = m.phase().clone() else {
            panic!()
        };
        assert!(why.contains("fed") && why.contains("step 9"), "{why}");
    }
}
