//! The distributed run on this machine: the four services as child processes on loopback with
//! Zenoh peer-to-peer (no router, no docker, [`crate::children`]), this process as the recorder
//! ([`record_run`]) or only their supervisor ([`watch_run`]).
//!
//! When the time-master reports a lost participant (it died or hung), its service is killed if
//! still there and started again ([`Losses`], the one policy of both), and the run recovers
//! from its last checkpoint; a child that exits early without a recovery fails the run with its
//! name; Ctrl-C stops them all, and dropping [`Children`] kills whatever is left. Faults can be
//! injected on purpose (`--kill`, `--hang`) for fault experiments.

use std::collections::BTreeSet;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, sync_channel, Receiver, RecvTimeoutError, SyncSender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use skidsim_lockstep::access::{parse_participants, Credentials, DEFAULT_PARTICIPANTS, OBSERVER};
use skidsim_lockstep::drive::drive;
use skidsim_lockstep::liveliness::TOKEN_GRACE;
use skidsim_lockstep::network::NetworkOptions;
use skidsim_lockstep::participant::{Participant, Stop};
use skidsim_lockstep::poller::Driving;
use skidsim_lockstep::watch::MasterWatch;
use skidsim_model::sample::Sample;
use skidsim_model::scenario::Scenario;
use skidsim_protocol::keys::Keys;
use skidsim_protocol::wire::{Lost, MasterMessage, Report};
use skidsim_services::recorder::{recorder_spec, Recorder, RECORDER_NAME};
use skidsim_services::service::scenario_of;

use crate::children::Children;
use crate::launch::{join_timeout, master_report, Launch};
use crate::process_faults::ProcessFault;
use crate::run_status::{self, Phase};
use crate::service_binaries::{service_of, SERVICES};

/// A run id unique on this machine: the scenario's name, this process and the time.
pub(crate) fn new_run_id(scenario: &Scenario) -> String {
    let name: String = scenario
        .name
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || *c == '-')
        .take(32)
        .collect();
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("{name}-{}-{nanos}", std::process::id())
}

/// What a distributed run gave besides its samples.
pub struct NetworkOutcome {
    /// Why the run did not complete, naming the service and its step.
    pub error: Option<String>,
    /// Wall time from the first sample to the last.
    pub loop_seconds: f64,
    pub run_id: String,
    /// Every participant's final report (rejected messages, the recorder's digest), when the
    /// run ended normally.
    pub reports: Vec<Report>,
    /// Services restarted after they were lost.
    pub restarts: u32,
    /// Services that exited with a failure after their steps were done (warnings).
    pub late_exits: Vec<String>,
    /// Whether the run was secured (mutual TLS and access control).
    pub secured: bool,
    /// Times the run stalled and went back to a checkpoint (the last time-master's count).
    pub stalls: u64,
}

/// What the recorder thread hands to the main thread.
pub enum Recorded<'a> {
    /// The run's scenario, as the time-master sent it (parsed, and its text), before the first
    /// sample.
    Started(&'a Scenario, &'a str),
    Sample(&'a Sample),
    /// A checkpoint is about to be taken: what was handed over so far must reach the files,
    /// which the checkpoint waits for.
    Flush,
}

enum FromRecorder {
    Started(Box<Scenario>, String),
    Sample(Box<Sample>),
    Recovering(Vec<Lost>),
    /// The recorder waits for the samples it handed over to be written: the answer says how
    /// that went.
    Flush(SyncSender<Result<(), String>>),
}

/// Where a recorded run comes from and what may stop it.
pub struct Source<'a> {
    pub network: NetworkOptions,
    /// Faults to inject into the children when the recorder reaches their time.
    pub faults: Vec<ProcessFault>,
    /// The first step to record: 0, or a resumed run's checkpoint.
    pub from_step: u64,
    pub run_id: String,
    pub join_timeout: Duration,
    /// Pin the recorder (and its Zenoh threads) to this CPU.
    pub cpu: Option<usize>,
    pub interrupted: &'a AtomicBool,
    /// The run's child processes, watched while recording (none when joining a run started
    /// elsewhere).
    pub children: Option<&'a mut Children>,
    pub log_dir: Option<&'a Path>,
}

/// Joins the run as its recorder and hands `on_event` the scenario, then every sample in step
/// order, until the run ends, fails, a watched child dies or the user interrupts.
pub fn record_run(
    mut source: Source<'_>,
    mut on_event: impl FnMut(Recorded<'_>) -> anyhow::Result<()>,
) -> anyhow::Result<NetworkOutcome> {
    source
        .network
        .check_identity(RECORDER_NAME)
        .map_err(|e| anyhow!(e))?;
    let (tx, rx) = sync_channel::<FromRecorder>(1 << 16);
    let recorder = spawn_recorder(&source, tx)?;
    let mut recording = Recording::new(std::mem::take(&mut source.faults));
    let recorder_ended = recording.follow(&rx, &mut source, &mut on_event)?;
    let loop_seconds = seconds_since(recording.first_sample);
    if !recorder_ended {
        // Stop everything now: the recorder thread sees the master go (or stalls) and ends.
        if let Some(children) = source.children.as_mut() {
            children.kill_all();
        }
        drop(recorder);
        return Ok(recording.stopped(&source, loop_seconds));
    }
    let result = recorder
        .join()
        .map_err(|_| anyhow!("the recorder thread panicked"))?;
    Ok(recording.ended(&mut source, result, loop_seconds))
}

/// Starts the recorder's thread: it joins the run, tells the scenario, then hands over every
/// sample and waits at each checkpoint until what it handed over is written.
fn spawn_recorder(
    source: &Source<'_>,
    tx: SyncSender<FromRecorder>,
) -> std::io::Result<JoinHandle<Result<Vec<Report>, Stop>>> {
    let (network, run, spec, cpu, from_step) = (
        source.network.clone(),
        source.run_id.clone(),
        recorder_spec(source.join_timeout),
        source.cpu,
        source.from_step,
    );
    std::thread::Builder::new().name("recorder".into()).spawn(
        move || -> Result<Vec<Report>, Stop> {
            if let Some(cpu) = cpu {
                crate::placement::pin_current_thread(cpu);
            }
            let mut p = Participant::join(&network, &run, spec)?;
            let scenario = scenario_of(&p)?;
            let notices = tx.clone();
            p.on_recovering(Box::new(move |lost| {
                let _ = notices.try_send(FromRecorder::Recovering(lost.to_vec()));
            }));
            let text = p.config().scenario_toml.clone();
            let _ = tx.send(FromRecorder::Started(Box::new(scenario.clone()), text));
            let flushes = tx.clone();
            let recorder = Recorder::resuming(&scenario, from_step, move |s| {
                let _ = tx.send(FromRecorder::Sample(Box::new(*s)));
            })
            .on_flush(Box::new(move || {
                let (answer, answered) = sync_channel(1);
                let stopped = || "the recording stopped".to_string();
                flushes
                    .send(FromRecorder::Flush(answer))
                    .map_err(|_| stopped())?;
                answered.recv().map_err(|_| stopped())?
            }));
            drive(p, recorder, scenario.steps, Driving::OnThread)
        },
    )
}

/// The one policy for the losses the time-master announces (the notice repeats): each loss, by
/// participant and instance, is acted on once; a service of this run that was lost is
/// restarted, as often as `--restarts` allows. A loss still announced after its service was
/// started again is one whose replacement has not joined yet: if that replacement has exited
/// (killed before it could join, or it gave up), it is restarted again.
#[derive(Default)]
struct Losses {
    handled: BTreeSet<(String, u64)>,
}

impl Losses {
    /// Restarts the services newly lost, and those whose replacement exited before it joined
    /// (none where this process starts none); the services restarted, or why one could not be.
    fn recover(
        &mut self,
        lost: Vec<Lost>,
        mut children: Option<&mut Children>,
    ) -> Result<Vec<&'static str>, String> {
        let mut restarted = Vec::new();
        for l in lost {
            let new = self.handled.insert((l.name.clone(), l.instance));
            let (Some(children), Some(service)) = (children.as_deref_mut(), service_of(&l.name))
            else {
                continue;
            };
            if !new && children.exited(service).is_none() {
                continue;
            }
            children
                .restart(service, &l.why)
                .map_err(|e| format!("{e:#}"))?;
            restarted.push(service);
        }
        Ok(restarted)
    }

    /// The run's restarts: this process's, or, where others restart the services (docker for a
    /// recorder under compose), the losses the time-master announced, each a restart of the run.
    fn restarts(&self, children: Option<&Children>) -> u32 {
        children.map_or(self.handled.len() as u32, Children::restarts)
    }
}

/// What the recording of a run saw, message by message from the recorder's thread.
struct Recording {
    /// Faults to inflict, and once the scenario is known, the step each waits for.
    faults: Vec<ProcessFault>,
    pending: Vec<(u64, ProcessFault)>,
    losses: Losses,
    interrupted: bool,
    /// Why the samples could not be recorded, if they could not.
    not_recorded: Option<String>,
    /// A service that exits early: its exit is reported unless the time-master says, within a
    /// second, what happened (it names the participant that died or hung, not its peers that
    /// were aborted because of it).
    child_failure: Option<ChildFailure>,
    /// Services that exited with a failure once their steps were done: the time-master does not
    /// count them as lost, and the run loses nothing, so they are warnings.
    late_exits: Vec<String>,
    first_sample: Option<Instant>,
    last_sample: Option<Instant>,
    last_step: Option<u64>,
}

impl Recording {
    fn new(faults: Vec<ProcessFault>) -> Recording {
        Recording {
            faults,
            pending: Vec::new(),
            losses: Losses::default(),
            interrupted: false,
            not_recorded: None,
            child_failure: None,
            late_exits: Vec::new(),
            first_sample: None,
            last_sample: None,
            last_step: None,
        }
    }

    /// Follows the recorder until its thread ends (true) or the recording must stop (false):
    /// a sample not recorded, a child failed, the user interrupted.
    fn follow(
        &mut self,
        rx: &Receiver<FromRecorder>,
        source: &mut Source<'_>,
        on_event: &mut impl FnMut(Recorded<'_>) -> anyhow::Result<()>,
    ) -> anyhow::Result<bool> {
        loop {
            let go_on = match rx.recv_timeout(Duration::from_millis(20)) {
                Ok(FromRecorder::Started(scenario, text)) => {
                    self.pending = self
                        .faults
                        .iter()
                        .map(|f| (scenario.step_of(f.at), f.clone()))
                        .collect();
                    on_event(Recorded::Started(&scenario, &text))?;
                    true
                }
                Ok(FromRecorder::Sample(sample)) => self.on_sample(&sample, source, on_event),
                Ok(FromRecorder::Flush(answer)) => self.on_flush(answer, on_event),
                Ok(FromRecorder::Recovering(lost)) => {
                    self.on_recovering(lost, source.children.as_deref_mut());
                    true
                }
                Err(RecvTimeoutError::Disconnected) => return Ok(true),
                Err(RecvTimeoutError::Timeout) => self.on_quiet(source),
            };
            // Checked at every message, not only when none comes: a run that streams samples
            // without a pause stops at once too.
            if go_on && source.interrupted.load(Ordering::Relaxed) {
                self.interrupted = true;
            }
            if !go_on || self.interrupted {
                return Ok(false);
            }
        }
    }

    /// Hands a sample over and inflicts the faults whose time it reached.
    fn on_sample(
        &mut self,
        sample: &Sample,
        source: &mut Source<'_>,
        on_event: &mut impl FnMut(Recorded<'_>) -> anyhow::Result<()>,
    ) -> bool {
        self.first_sample.get_or_insert_with(Instant::now);
        self.last_sample = Some(Instant::now());
        if let Err(e) = on_event(Recorded::Sample(sample)) {
            self.not_recorded = Some(format!("{e:#}"));
            return false;
        }
        self.last_step = Some(sample.step);
        if let Some(children) = source.children.as_mut() {
            while let Some(i) = self.pending.iter().position(|(s, _)| *s <= sample.step) {
                children.inflict(&self.pending.remove(i).1);
            }
        }
        true
    }

    /// Writes what was handed over before a checkpoint and tells the recorder how that went.
    fn on_flush(
        &mut self,
        answer: SyncSender<Result<(), String>>,
        on_event: &mut impl FnMut(Recorded<'_>) -> anyhow::Result<()>,
    ) -> bool {
        let flushed = on_event(Recorded::Flush).map_err(|e| format!("{e:#}"));
        let failed = flushed.as_ref().err().cloned();
        let _ = answer.send(flushed);
        match failed {
            Some(why) => {
                self.not_recorded = Some(why);
                false
            }
            None => true,
        }
    }

    /// Restarts the services lost; a service's exit that a recovery is for is no failure.
    fn on_recovering(&mut self, lost: Vec<Lost>, children: Option<&mut Children>) {
        match self.losses.recover(lost, children) {
            Err(why) => {
                self.child_failure = Some(ChildFailure {
                    service: None,
                    why,
                    since: Instant::now(),
                })
            }
            Ok(restarted) => {
                if self
                    .child_failure
                    .as_ref()
                    .is_some_and(|f| f.service.is_some_and(|s| restarted.contains(&s)))
                {
                    self.child_failure = None;
                }
            }
        }
    }

    /// With no message: notices a child that exited early, and decides, once the time-master
    /// had time to explain it, whether its exit fails the run (false) or is a warning.
    fn on_quiet(&mut self, source: &mut Source<'_>) -> bool {
        if self.child_failure.is_none() {
            if let Some(failure) = exited_child(source) {
                let fatal = failure.service.is_none();
                self.child_failure = Some(failure);
                if fatal {
                    return false;
                }
            }
        }
        // The time-master counts a vanished participant as lost after TOKEN_GRACE; its
        // recovery notice (or its failure of the run) comes within a second after. If none came
        // and the run went on, the service had finished its steps.
        if let Some(failure) = self
            .child_failure
            .take_if(|f| f.since.elapsed() > TOKEN_GRACE + Duration::from_secs(1))
        {
            let went_on = self
                .last_sample
                .is_some_and(|t| t > failure.since + TOKEN_GRACE);
            if went_on && failure.service.is_some() {
                self.late_exits
                    .push(failure.excuse(source.children.as_deref_mut()));
            } else {
                self.child_failure = Some(failure);
                return false;
            }
        }
        true
    }

    /// The outcome of a recording stopped before the recorder's end, with why.
    fn stopped(self, source: &Source<'_>, loop_seconds: f64) -> NetworkOutcome {
        let recorded = describe(self.last_step);
        let why = match (self.not_recorded, self.interrupted) {
            (Some(why), _) => why,
            (None, true) => "interrupted".to_string(),
            (None, false) => self.child_failure.map(|f| f.why).unwrap_or_default(),
        };
        NetworkOutcome {
            error: Some(format!("{why} (last recorded step: {recorded})")),
            loop_seconds,
            run_id: source.run_id.clone(),
            reports: vec![],
            restarts: self.losses.restarts(source.children.as_deref()),
            late_exits: self.late_exits,
            secured: source.network.credentials.is_some(),
            stalls: 0,
        }
    }

    /// The outcome once the recorder's run ended as `result` says: the children waited for
    /// after a normal end, nobody after a failure (one of them may be hung).
    fn ended(
        mut self,
        source: &mut Source<'_>,
        result: Result<Vec<Report>, Stop>,
        loop_seconds: f64,
    ) -> NetworkOutcome {
        let recorded = describe(self.last_step);
        let grace = if result.is_ok() {
            // The time-master ended the run with every participant's final report: a service
            // that exited badly did so after its steps were done.
            if let Some(failure) = self.child_failure.take() {
                self.late_exits
                    .push(failure.excuse(source.children.as_deref_mut()));
            }
            Duration::from_secs(5)
        } else {
            Duration::ZERO
        };
        let problems = source
            .children
            .as_mut()
            .map(|c| c.wait_all(grace))
            .unwrap_or_default();
        let (error, reports) = match (result, self.child_failure) {
            (Ok(reports), _) => {
                self.late_exits.extend(problems.into_iter().map(late_exit));
                (None, reports)
            }
            (Err(stop @ Stop::Aborted(_)), _) | (Err(stop), None) => (
                Some(format!("{stop} (last recorded step: {recorded})")),
                vec![],
            ),
            (Err(_), Some(failure)) => (
                Some(format!("{} (last recorded step: {recorded})", failure.why)),
                vec![],
            ),
        };
        NetworkOutcome {
            error,
            loop_seconds,
            run_id: source.run_id.clone(),
            reports,
            restarts: self.losses.restarts(source.children.as_deref()),
            late_exits: self.late_exits,
            secured: source.network.credentials.is_some(),
            stalls: 0,
        }
    }
}

/// A watched child that exited early, with why: a component's failure of its code (which
/// fails the run at once: the same code would fail again after a restart), else its exit
/// status and where its log is.
fn exited_child(source: &mut Source<'_>) -> Option<ChildFailure> {
    let children = source.children.as_mut()?;
    let (name, status) = children.exited_early()?;
    if let Some(why) = children.component_failure(name) {
        return Some(ChildFailure {
            service: None,
            why,
            since: Instant::now(),
        });
    }
    let log = source
        .log_dir
        .map(|d| format!("; see {}", d.join(format!("{name}.log")).display()))
        .unwrap_or_default();
    Some(ChildFailure {
        service: Some(name),
        why: format!("{name} exited with {status}{log}"),
        since: Instant::now(),
    })
}

/// Wall time since the first sample, if one came.
fn seconds_since(first: Option<Instant>) -> f64 {
    first.map_or(0.0, |t| t.elapsed().as_secs_f64())
}

/// A service's exit, or a failed restart, that the time-master has not explained yet.
struct ChildFailure {
    /// The service that exited (none for a restart refused).
    service: Option<&'static str>,
    why: String,
    since: Instant,
}

impl ChildFailure {
    /// The exit of a service that had finished its steps: no longer watched nor waited for, and
    /// a warning rather than a failure.
    fn excuse(self, children: Option<&mut Children>) -> String {
        if let (Some(service), Some(children)) = (self.service, children) {
            children.set_aside(service);
        }
        late_exit(self.why)
    }
}

/// Warns of a service that exited badly after its steps were done, and says so for the summary.
fn late_exit(why: String) -> String {
    let warning = format!("after its steps were done (nothing of the run is lost): {why}");
    eprintln!("warning: {warning}");
    warning
}

/// Starts the services for `scenario` on loopback and records the run through [`record_run`].
pub fn run_network(
    scenario_path: &Path,
    scenario: &Scenario,
    from_step: u64,
    launch: &Launch,
    interrupted: &AtomicBool,
    on_event: impl FnMut(Recorded<'_>) -> anyhow::Result<()>,
) -> anyhow::Result<NetworkOutcome> {
    let run = launch
        .run_id
        .clone()
        .unwrap_or_else(|| new_run_id(scenario));
    Keys::new(&run)?;
    let participants = participants(launch)?;
    std::fs::create_dir_all(&launch.log_dir)
        .with_context(|| format!("creating {}", launch.log_dir.display()))?;
    let mut children = Children::new(launch, &run, scenario_path, participants);
    remove_stale_files(&children, launch)?;
    children.start_time_master(launch.port)?;
    let endpoint = children.endpoint().to_string();
    let client_endpoint = match &launch.credentials {
        Some(_) => Credentials::endpoint(&endpoint),
        None => endpoint.clone(),
    };
    match &launch.credentials {
        Some(dir) => println!(
            "run {run}: time-master on {client_endpoint} (secured: clients use {})",
            dir.join("{injector,observer}").display()
        ),
        None => println!("run {run}: time-master on {endpoint}"),
    }
    if let Some(out) = &launch.status_in {
        run_status::update(out, |s| {
            s.phase = Phase::Running;
            s.run_id = Some(run.clone());
            s.endpoint = Some(client_endpoint);
        })?;
    }
    for service in &SERVICES[1..] {
        children.start(service)?;
    }
    let identity = if launch.record {
        RECORDER_NAME
    } else {
        OBSERVER
    };
    let network = NetworkOptions {
        listen: vec!["tcp/127.0.0.1:0".into()],
        connect: vec![endpoint],
        lowlatency: launch.lowlatency,
        config_file: None,
        credentials: launch.credentials.as_ref().map(|d| d.join(identity)),
        ..NetworkOptions::default()
    };
    if !launch.record {
        return watch_run(&mut children, &network, &run, interrupted)
            .map(|o| with_stalls(o, launch));
    }
    let source = Source {
        network,
        faults: launch.faults.clone(),
        from_step,
        run_id: run,
        join_timeout: join_timeout(&launch.master),
        cpu: launch.aux_cpu,
        interrupted,
        children: Some(&mut children),
        log_dir: Some(&launch.log_dir),
    };
    record_run(source, on_event).map(|o| with_stalls(o, launch))
}

/// Removes what an earlier run in the same folder left that this run's would be taken for: the
/// failures its components reported, its time-master's report.
fn remove_stale_files(children: &Children, launch: &Launch) -> anyhow::Result<()> {
    for service in &SERVICES[1..] {
        let stale = children.error_file(service);
        if stale.exists() {
            std::fs::remove_file(&stale)
                .with_context(|| format!("removing {}", stale.display()))?;
        }
    }
    let _ = std::fs::remove_file(master_report(launch));
    Ok(())
}

/// The outcome with the stalls the time-master counted, if it said (it may have been killed).
fn with_stalls(mut outcome: NetworkOutcome, launch: &Launch) -> NetworkOutcome {
    let report: Option<serde_json::Value> = std::fs::read_to_string(master_report(launch))
        .ok()
        .and_then(|text| serde_json::from_str(&text).ok());
    outcome.stalls = report.and_then(|r| r["stalls"].as_u64()).unwrap_or(0);
    outcome
}

/// The participants the time-master waits for: the services, this process's recorder (unless it
/// only supervises) and the federates, as `--participants` takes them.
fn participants(launch: &Launch) -> anyhow::Result<String> {
    let recorder = format!("{RECORDER_NAME}={RECORDER_NAME}");
    let mut items: Vec<String> = DEFAULT_PARTICIPANTS
        .split(',')
        .filter(|p| launch.record || *p != recorder)
        .map(String::from)
        .collect();
    items.extend(
        launch
            .master
            .federates
            .iter()
            .map(|n| format!("{n}=federate")),
    );
    parse_participants(&items).map_err(|e| anyhow!("--federate: {e}"))?;
    if let Some(name) = &launch.master.force_federate {
        if !launch.master.federates.contains(name) {
            anyhow::bail!("--force-federate {name}: not one of the --federate names");
        }
    }
    Ok(items.join(","))
}

/// Supervises a run that this process does not record: restarts the services the time-master
/// reports lost, as [`record_run`] does, until the time-master exits.
fn watch_run(
    children: &mut Children,
    network: &NetworkOptions,
    run: &str,
    interrupted: &AtomicBool,
) -> anyhow::Result<NetworkOutcome> {
    let (tx, rx) = channel();
    let _watch = MasterWatch::open(network, &Keys::new(run)?, tx).map_err(|e| anyhow!(e))?;
    let started = Instant::now();
    let mut losses = Losses::default();
    let mut reports = Vec::new();
    let mut aborted = None;
    let error = 'watch: loop {
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(MasterMessage::Recovering(lost)) => {
                if let Err(why) = losses.recover(lost, Some(&mut *children)) {
                    break 'watch Some(why);
                }
            }
            Ok(MasterMessage::Finished(end)) => reports = end,
            Ok(MasterMessage::Abort(why)) => aborted = Some(why),
            Ok(_) | Err(_) => {}
        }
        if interrupted.load(Ordering::Relaxed) {
            break Some("interrupted".to_string());
        }
        if let Some(status) = children.exited(SERVICES[0]) {
            break match (status.success(), aborted.take()) {
                (true, _) => None,
                (false, Some(why)) => Some(why),
                (false, None) => Some(format!(
                    "the time-master exited with {status}; see {}",
                    children.log_dir().join("time-master.log").display()
                )),
            };
        }
    };
    let late_exits = match error {
        None => children
            .wait_all(Duration::from_secs(5))
            .into_iter()
            .map(late_exit)
            .collect(),
        Some(_) => {
            children.kill_all();
            vec![]
        }
    };
    Ok(NetworkOutcome {
        error,
        loop_seconds: started.elapsed().as_secs_f64(),
        run_id: run.to_string(),
        reports,
        restarts: losses.restarts(Some(&*children)),
        late_exits,
        secured: network.credentials.is_some(),
        stalls: 0,
    })
}

fn describe(step: Option<u64>) -> String {
    step.map_or_else(|| "none".to_string(), |s| s.to_string())
}
