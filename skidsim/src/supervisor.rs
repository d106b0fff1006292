//! The distributed run on this machine: the four services as child processes on loopback with
//! Zenoh peer-to-peer (no router, no docker), this process as the recorder.
//!
//! Children are placed, watched, restarted and torn down here. When the time-master reports a
//! lost participant (it died or hung), its service is killed if still there and started again,
//! and the run recovers from its last checkpoint; a child that exits early without a recovery
//! fails the run with its name; Ctrl-C stops them all, and dropping [`Children`] kills whatever
//! is left. Faults can be injected on purpose (`--kill`, `--hang`) for fault experiments.

use std::collections::BTreeSet;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, sync_channel, RecvTimeoutError, SyncSender};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use skidsim_lockstep::access::{
    parse_participants, write_credentials, Credentials, DEFAULT_PARTICIPANTS, OBSERVER,
};
use skidsim_lockstep::drive::drive;
use skidsim_lockstep::liveliness::TOKEN_GRACE;
use skidsim_lockstep::network::{free_loopback_port, NetworkOptions};
use skidsim_lockstep::participant::{Participant, Stop};
use skidsim_lockstep::poller::Driving;
use skidsim_lockstep::recorder::{recorder_spec, Recorder, RECORDER_NAME};
use skidsim_lockstep::watch::MasterWatch;
use skidsim_model::sample::Sample;
use skidsim_model::scenario::Scenario;
use skidsim_protocol::keys::Keys;
use skidsim_protocol::wire::{Lost, MasterMessage, Report};

use crate::cli::MasterArgs;
use crate::components::{self, Components, PythonComponent};
use crate::process_faults::{ProcessFault, ProcessFaultKind};

/// The service binaries, in start order: the time-master first, as everyone connects to it.
pub const SERVICES: [&str; 4] = [
    "time-master",
    "plant-service",
    "controller-service",
    "trajectory-service",
];

/// How to launch a run.
#[derive(Clone, Debug)]
pub struct Launch {
    /// Where the service binaries are.
    pub bin_dir: PathBuf,
    /// Each child's stdout and stderr go to `<log_dir>/<service>.log`.
    pub log_dir: PathBuf,
    /// Replay this event log instead of the scenario's events.
    pub events: Option<PathBuf>,
    /// Where the time-master writes the run's event log.
    pub event_log: Option<PathBuf>,
    pub lowlatency: bool,
    /// Pin the plant and the controller, whose round trip is every step's critical path, to this
    /// CPU (a round trip within one CPU is the cheapest: docs/speed.md).
    pub cpu: Option<usize>,
    /// Pin the others (time-master, trajectory, this recorder), which run beside the loop, to
    /// this CPU.
    pub aux_cpu: Option<usize>,
    /// The run id, or one made from the scenario's name, this process and the time.
    pub run_id: Option<String>,
    /// The time-master's loopback port, or a free one.
    pub port: Option<u16>,
    /// Secure the run with the credentials in this folder, one sub-folder per identity
    /// (`skidsim credentials`): each service gets its own.
    pub credentials: Option<PathBuf>,
    /// Where the time-master keeps the last checkpoint, for `skidsim resume`.
    pub checkpoint_file: Option<PathBuf>,
    /// Resume the run saved in `checkpoint_file` instead of starting it.
    pub resume: bool,
    /// Where the time-master keeps every checkpoint (for forks), if anywhere.
    pub keep_checkpoints: Option<PathBuf>,
    /// Pace the run at this multiple of real time.
    pub real_time: Option<f64>,
    /// How often each service may be restarted after it was lost (0: a lost service fails the
    /// run).
    pub restarts: u32,
    /// Faults to inject into the run's processes.
    pub faults: Vec<ProcessFault>,
    /// The federates the run waits for, and the time-master's settings.
    pub master: MasterArgs,
    /// Whether this process joins as the recorder, or only supervises.
    pub record: bool,
    /// Python components in the place of services.
    pub components: Components,
}

/// The credentials of a secured local run: given, or made for this one run in a private
/// temporary folder that is removed when this is dropped.
pub enum RunCredentials {
    Given(PathBuf),
    Temporary(PathBuf),
}

impl RunCredentials {
    /// Credentials for the default participants (those `skidsim run` starts), valid a day.
    pub fn temporary() -> anyhow::Result<Self> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        let dir = std::env::temp_dir().join(format!(
            "skidsim-credentials-{}-{nanos}",
            std::process::id()
        ));
        let participants = parse_participants(&DEFAULT_PARTICIPANTS.split(',').collect::<Vec<_>>())
            .map_err(|e| anyhow!(e))?;
        write_credentials(&dir, &participants, &[], 1)?;
        Ok(RunCredentials::Temporary(dir))
    }

    pub fn root(&self) -> &Path {
        match self {
            RunCredentials::Given(dir) | RunCredentials::Temporary(dir) => dir,
        }
    }
}

impl Drop for RunCredentials {
    fn drop(&mut self) {
        if let RunCredentials::Temporary(dir) = self {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

/// The identity (participant name) of a service started here: its name without `-service`.
fn identity(service: &str) -> &str {
    service.strip_suffix("-service").unwrap_or(service)
}

/// The service binary of a participant name.
fn service_of(participant: &str) -> Option<&'static str> {
    SERVICES
        .iter()
        .copied()
        .find(|s| s.strip_suffix("-service") == Some(participant))
}

/// Where the service binaries are: `$SKIDSIM_BIN_DIR`, else beside this executable (or one
/// level up, for test executables under `target/*/deps`).
pub fn default_bin_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("SKIDSIM_BIN_DIR") {
        return PathBuf::from(dir);
    }
    let exe = std::env::current_exe().unwrap_or_default();
    let dir = exe.parent().map(Path::to_path_buf).unwrap_or_default();
    if dir.join(SERVICES[0]).exists() {
        return dir;
    }
    dir.parent().map(Path::to_path_buf).unwrap_or(dir)
}

/// The children of a run, and what it takes to start one again; those still running are killed
/// on drop.
pub struct Children {
    children: Vec<(&'static str, Child)>,
    launch: Launch,
    run: String,
    endpoint: String,
    scenario: PathBuf,
    /// The time-master's `--participants`.
    participants: String,
    /// Restarts so far, by service.
    restarted: std::collections::BTreeMap<&'static str, u32>,
}

impl Children {
    /// The first child that exited with a failure, or before the end, and its status.
    fn exited_early(&mut self) -> Option<(&'static str, ExitStatus)> {
        self.children
            .iter_mut()
            .find_map(|(name, child)| match child.try_wait() {
                Ok(Some(status)) if !status.success() => Some((*name, status)),
                _ => None,
            })
    }

    /// How `service` exited, once it has.
    fn exited(&mut self, service: &str) -> Option<ExitStatus> {
        let (_, child) = self.children.iter_mut().find(|(n, _)| *n == service)?;
        child.try_wait().ok().flatten()
    }

    /// The Python component started in the place of `service`, if any.
    fn component(&self, service: &str) -> Option<&PythonComponent> {
        self.launch.components.of(identity(service))
    }

    /// Where the component in the place of `service` reports a failure of its code.
    fn error_file(&self, service: &str) -> PathBuf {
        self.launch
            .log_dir
            .join(format!("{}.error", identity(service)))
    }

    /// The failure of its code the component in the place of `service` reported, if any: it
    /// ends the run, as the same code would fail the same way again after a restart.
    fn component_failure(&self, service: &str) -> Option<String> {
        self.component(service)
            .and_then(|_| components::failure(&self.error_file(service)))
    }

    fn start(&mut self, service: &'static str) -> anyhow::Result<()> {
        let child = spawn(service, self)?;
        self.children.retain(|(name, _)| *name != service);
        self.children.push((service, child));
        Ok(())
    }

    /// Starts the time-master on `port`, or on a free one, and waits until it listens. Another
    /// process may still bind a port found free before the time-master does: then the
    /// time-master exits at once, and is started again on another port (unless `port` was given).
    fn start_time_master(&mut self, port: Option<u16>) -> anyhow::Result<()> {
        const ATTEMPTS: u32 = 3;
        for attempt in 1..=ATTEMPTS {
            let chosen = match port {
                Some(p) => p,
                None => free_loopback_port()?,
            };
            self.endpoint = format!("tcp/127.0.0.1:{chosen}");
            self.start(SERVICES[0])?;
            match wait_until_listening(chosen, self) {
                Err(e) if port.is_none() && attempt < ATTEMPTS && self.exited_early().is_some() => {
                    eprintln!("warning: {e:#}; trying another port");
                }
                result => return result,
            }
        }
        unreachable!("the last attempt returns")
    }

    /// Kills `service` if it is still there (a hung one) and starts it again; an error once it
    /// was restarted as often as allowed.
    fn restart(&mut self, service: &'static str, why: &str) -> anyhow::Result<()> {
        if let Some(failure) = self.component_failure(service) {
            anyhow::bail!("{failure}");
        }
        let count = self.restarted.entry(service).or_default();
        if *count >= self.launch.restarts {
            anyhow::bail!(
                "{service} was lost ({why}) after {count} restart(s), the most allowed (--restarts {})",
                self.launch.restarts
            );
        }
        *count += 1;
        let count = *count;
        if let Some((_, child)) = self.children.iter_mut().find(|(n, _)| *n == service) {
            let _ = child.kill();
            let _ = child.wait();
        }
        eprintln!(
            "{service} {why}: restarting it (restart {count} of at most {})",
            self.launch.restarts
        );
        self.start(service)
    }

    /// Applies a fault to a service: SIGKILL or SIGSTOP.
    fn inflict(&mut self, fault: &ProcessFault) {
        let Some((_, child)) = self.children.iter_mut().find(|(n, _)| *n == fault.service) else {
            return;
        };
        eprintln!("fault: {fault}");
        match fault.kind {
            ProcessFaultKind::Kill => {
                let _ = child.kill();
            }
            ProcessFaultKind::Hang => {
                let _ = Command::new("kill")
                    .arg("-STOP")
                    .arg(child.id().to_string())
                    .status();
            }
        }
    }

    /// Forgets a service that exited after its steps were done: it is neither watched nor
    /// waited for any more.
    fn set_aside(&mut self, service: &str) {
        self.children.retain(|(name, _)| *name != service);
    }

    /// Restarts in all.
    fn restarts(&self) -> u32 {
        self.restarted.values().sum()
    }

    /// Kills every child still running.
    fn kill_all(&mut self) {
        for (_, child) in &mut self.children {
            if let Ok(None) = child.try_wait() {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
    }

    /// Waits up to `grace` for every child to exit; returns the ones that failed or had to be killed.
    fn wait_all(&mut self, grace: Duration) -> Vec<String> {
        let deadline = Instant::now() + grace;
        let mut problems = Vec::new();
        for (name, child) in &mut self.children {
            loop {
                match child.try_wait() {
                    Ok(Some(status)) => {
                        if !status.success() {
                            problems.push(format!("{name} exited with {status}"));
                        }
                        break;
                    }
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(10))
                    }
                    _ => {
                        let _ = child.kill();
                        let _ = child.wait();
                        problems.push(format!("{name} did not exit and was killed"));
                        break;
                    }
                }
            }
        }
        problems
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        self.kill_all();
    }
}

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
    let from_step = source.from_step;
    let (network, run, spec, cpu) = (
        source.network.clone(),
        source.run_id.clone(),
        recorder_spec(source.join_timeout),
        source.cpu,
    );
    let recorder = std::thread::Builder::new().name("recorder".into()).spawn(
        move || -> Result<Vec<Report>, Stop> {
            if let Some(cpu) = cpu {
                crate::placement::pin_current_thread(cpu);
            }
            let mut p = Participant::join(&network, &run, spec)?;
            let scenario = skidsim_scenario::parse(&p.config().scenario_toml).map_err(|e| {
                Stop::Refused(format!(
                    "the time-master's scenario does not parse here: {e}"
                ))
            })?;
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
    )?;

    let mut interrupted = false;
    // Why the samples could not be recorded, if they could not.
    let mut not_recorded: Option<String> = None;
    let mut recorder_ended = false;
    // A service that exits early: its exit is reported unless the time-master says, within a
    // second, what happened (it names the participant that died or hung, not its peers that
    // were aborted because of it).
    let mut child_failure: Option<ChildFailure> = None;
    // Services that exited with a failure once their steps were done: the time-master does not
    // count them as lost, and the run loses nothing, so they are warnings.
    let mut late_exits: Vec<String> = Vec::new();
    let mut first_sample: Option<Instant> = None;
    let mut last_sample: Option<Instant> = None;
    let mut last_step = None;
    let faults = std::mem::take(&mut source.faults);
    // The faults not yet inflicted, with the step each waits for (known once the scenario is).
    let mut pending: Vec<(u64, ProcessFault)> = Vec::new();
    // The losses already acted on, by participant and instance (the notice repeats).
    let mut handled: BTreeSet<(String, u64)> = Default::default();
    loop {
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(FromRecorder::Started(scenario, text)) => {
                pending = faults
                    .iter()
                    .map(|f| (scenario.step_of(f.at), f.clone()))
                    .collect();
                on_event(Recorded::Started(&scenario, &text))?
            }
            Ok(FromRecorder::Sample(sample)) => {
                first_sample.get_or_insert_with(Instant::now);
                last_sample = Some(Instant::now());
                if let Err(e) = on_event(Recorded::Sample(&sample)) {
                    not_recorded = Some(format!("{e:#}"));
                    break;
                }
                last_step = Some(sample.step);
                if let Some(children) = source.children.as_mut() {
                    while let Some(i) = pending.iter().position(|(s, _)| *s <= sample.step) {
                        children.inflict(&pending.remove(i).1);
                    }
                }
            }
            Ok(FromRecorder::Flush(answer)) => {
                let flushed = on_event(Recorded::Flush).map_err(|e| format!("{e:#}"));
                let failed = flushed.as_ref().err().cloned();
                let _ = answer.send(flushed);
                if let Some(why) = failed {
                    not_recorded = Some(why);
                    break;
                }
            }
            Ok(FromRecorder::Recovering(lost)) => {
                // Counted whoever restarts them (this process, or docker for a recorder under
                // compose): each loss recovered from is a restart of the run.
                let lost: Vec<Lost> = lost
                    .into_iter()
                    .filter(|l| handled.insert((l.name.clone(), l.instance)))
                    .collect();
                let Some(children) = source.children.as_mut() else {
                    continue;
                };
                for l in lost {
                    let Some(service) = service_of(&l.name) else {
                        continue;
                    };
                    if let Err(e) = children.restart(service, &l.why) {
                        child_failure = Some(ChildFailure {
                            service: None,
                            why: format!("{e:#}"),
                            since: Instant::now(),
                        });
                    } else if child_failure
                        .as_ref()
                        .is_some_and(|f| f.service == Some(service))
                    {
                        // Its exit is what the recovery is for, not a failure.
                        child_failure = None;
                    }
                }
            }
            Err(RecvTimeoutError::Disconnected) => {
                recorder_ended = true;
                break;
            }
            Err(RecvTimeoutError::Timeout) => {
                if child_failure.is_none() {
                    if let Some((name, status)) =
                        source.children.as_mut().and_then(|c| c.exited_early())
                    {
                        if let Some(why) = source
                            .children
                            .as_ref()
                            .and_then(|c| c.component_failure(name))
                        {
                            child_failure = Some(ChildFailure {
                                service: None,
                                why,
                                since: Instant::now(),
                            });
                            break;
                        }
                        let log = source
                            .log_dir
                            .map(|d| format!("; see {}", d.join(format!("{name}.log")).display()))
                            .unwrap_or_default();
                        child_failure = Some(ChildFailure {
                            service: Some(name),
                            why: format!("{name} exited with {status}{log}"),
                            since: Instant::now(),
                        });
                    }
                }
                // The time-master counts a vanished participant as lost after TOKEN_GRACE; its
                // recovery notice (or its failure of the run) comes within a second after. If
                // none came and the run went on, the service had finished its steps.
                if let Some(failure) = child_failure
                    .take_if(|f| f.since.elapsed() > TOKEN_GRACE + Duration::from_secs(1))
                {
                    let went_on = last_sample.is_some_and(|t| t > failure.since + TOKEN_GRACE);
                    if went_on && failure.service.is_some() {
                        late_exits.push(failure.excuse(source.children.as_deref_mut()));
                    } else {
                        child_failure = Some(failure);
                        break;
                    }
                }
            }
        }
        // Checked at every message, not only when none comes: a run that streams samples
        // without a pause stops at once too.
        if source.interrupted.load(Ordering::Relaxed) {
            interrupted = true;
            break;
        }
    }
    let loop_seconds = first_sample.map_or(0.0, |t| t.elapsed().as_secs_f64());
    let run_id = source.run_id.clone();
    let recorded = describe(last_step);
    if !recorder_ended {
        // Stop everything now: the recorder thread sees the master go (or stalls) and ends.
        if let Some(children) = source.children.as_mut() {
            children.kill_all();
        }
        drop(recorder);
        let why = match (not_recorded, interrupted) {
            (Some(why), _) => why,
            (None, true) => "interrupted".to_string(),
            (None, false) => child_failure.map(|f| f.why).unwrap_or_default(),
        };
        return Ok(NetworkOutcome {
            error: Some(format!("{why} (last recorded step: {recorded})")),
            loop_seconds,
            run_id,
            reports: vec![],
            restarts: restarts(source.children.as_deref(), &handled),
            late_exits,
            secured: source.network.credentials.is_some(),
            stalls: 0,
        });
    }
    let result = recorder
        .join()
        .map_err(|_| anyhow!("the recorder thread panicked"))?;
    // After a normal end the services exit by themselves; after a failure one of them may be
    // hung, so nobody is waited for.
    let grace = if result.is_ok() {
        Duration::from_secs(5)
    } else {
        Duration::ZERO
    };
    if result.is_ok() {
        // The time-master ended the run with every participant's final report: a service that
        // exited badly did so after its steps were done.
        if let Some(failure) = child_failure.take() {
            late_exits.push(failure.excuse(source.children.as_deref_mut()));
        }
    }
    let problems = source
        .children
        .as_mut()
        .map(|c| c.wait_all(grace))
        .unwrap_or_default();
    let (error, reports) = match (result, child_failure) {
        (Ok(reports), _) => {
            late_exits.extend(problems.into_iter().map(late_exit));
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
    Ok(NetworkOutcome {
        error,
        loop_seconds,
        run_id,
        reports,
        restarts: restarts(source.children.as_deref(), &handled),
        late_exits,
        secured: source.network.credentials.is_some(),
        stalls: 0,
    })
}

/// The run's restarts: this process's, or, where others restart the services, the losses the
/// time-master announced.
fn restarts(children: Option<&Children>, losses: &BTreeSet<(String, u64)>) -> u32 {
    children.map_or(losses.len() as u32, Children::restarts)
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
    let mut children = Children {
        children: Vec::new(),
        launch: launch.clone(),
        run: run.clone(),
        endpoint: String::new(),
        scenario: scenario_path.to_path_buf(),
        participants,
        restarted: Default::default(),
    };
    for service in &SERVICES[1..] {
        // A failure reported by an earlier run in this folder is not this run's.
        let stale = children.error_file(service);
        if stale.exists() {
            std::fs::remove_file(&stale)
                .with_context(|| format!("removing {}", stale.display()))?;
        }
    }
    // A report left by an earlier time-master of the run is not this one's.
    let _ = std::fs::remove_file(master_report(launch));
    children.start_time_master(launch.port)?;
    let endpoint = children.endpoint.clone();
    match &launch.credentials {
        Some(dir) => println!(
            "run {run}: time-master on {} (secured: clients use {})",
            Credentials::endpoint(&endpoint),
            dir.join("{injector,observer}").display()
        ),
        None => println!("run {run}: time-master on {endpoint}"),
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

/// Where the time-master writes what it did.
fn master_report(launch: &Launch) -> PathBuf {
    launch.log_dir.join("time-master.json")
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

/// How long the participants have to join: as given, else the services' default.
fn join_timeout(master: &MasterArgs) -> Duration {
    Duration::from_secs_f64(master.join_timeout.unwrap_or(30.0).clamp(0.1, 3600.0))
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
    let mut handled = std::collections::BTreeSet::new();
    let mut reports = Vec::new();
    let mut aborted = None;
    let error = 'watch: loop {
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(MasterMessage::Recovering(lost)) => {
                for l in lost {
                    let Some(service) = service_of(&l.name) else {
                        continue;
                    };
                    if handled.insert((l.name, l.instance)) {
                        if let Err(e) = children.restart(service, &l.why) {
                            break 'watch Some(format!("{e:#}"));
                        }
                    }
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
                    children.launch.log_dir.join("time-master.log").display()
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
        restarts: children.restarts(),
        late_exits,
        secured: network.credentials.is_some(),
        stalls: 0,
    })
}

/// Waits until the time-master accepts connections on `port` (or exits, or 30 s pass).
fn wait_until_listening(port: u16, children: &mut Children) -> anyhow::Result<()> {
    let deadline = Instant::now() + Duration::from_secs(30);
    let address = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    while std::net::TcpStream::connect_timeout(&address, Duration::from_millis(100)).is_err() {
        if let Some((name, status)) = children.exited_early() {
            anyhow::bail!(
                "{name} exited with {status} before listening on port {port}; see {}",
                children
                    .launch
                    .log_dir
                    .join(format!("{name}.log"))
                    .display()
            );
        }
        if Instant::now() > deadline {
            anyhow::bail!("the time-master did not listen on port {port} within 30 s");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(())
}

fn describe(step: Option<u64>) -> String {
    step.map_or_else(|| "none".to_string(), |s| s.to_string())
}

/// Makes the child receive SIGTERM when this process is gone, even killed with SIGKILL (no
/// handler of ours can run then): the services stop within a second instead of waiting out
/// their time-master's liveliness (docs/faults.md, "Termination"). Linux sends it when the
/// thread that started the child ends: every child is started from the main thread, which lives
/// as long as the process.
fn stop_with_parent(cmd: &mut Command) {
    use std::os::unix::process::CommandExt;
    let parent = std::process::id() as libc::pid_t;
    // SAFETY: the closure only calls prctl and getppid, both async-signal-safe.
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The parent may have died before the prctl: then nothing would signal the child.
            if libc::getppid() != parent {
                return Err(std::io::Error::other("the supervisor is gone"));
            }
            Ok(())
        });
    }
}

fn spawn(service: &'static str, children: &Children) -> anyhow::Result<Child> {
    let (launch, run, endpoint) = (&children.launch, &children.run, &children.endpoint);
    let bin = launch.bin_dir.join(service);
    // Appended to: a restarted service's log follows its predecessor's.
    let log = File::options()
        .create(true)
        .append(true)
        .open(launch.log_dir.join(format!("{service}.log")))?;
    let mut cmd = match children.component(service) {
        Some(component) => component.command(&children.error_file(service)),
        None => Command::new(&bin),
    };
    cmd.arg("--run-id")
        .arg(run)
        .arg("--join-timeout")
        .arg(join_timeout(&launch.master).as_secs_f64().to_string())
        // Only the credentials given here count, not some left in this environment.
        .env_remove("SKIDSIM_CREDENTIALS")
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log);
    if let Some(dir) = &launch.credentials {
        cmd.arg("--credentials").arg(dir.join(identity(service)));
    }
    if service == "time-master" {
        cmd.arg("--listen").arg(endpoint);
        match (&launch.checkpoint_file, launch.resume) {
            (Some(file), true) => cmd.arg("--resume").arg(file),
            _ => cmd.arg("--scenario").arg(&children.scenario),
        };
        cmd.arg("--participants").arg(&children.participants);
        let master = &launch.master;
        if let Some(name) = &master.force_federate {
            cmd.arg("--force-federate").arg(name);
        }
        if let Some(window) = master.window {
            cmd.arg("--window").arg(window.to_string());
        }
        if let Some(ms) = master.heartbeat_timeout_ms {
            cmd.arg("--heartbeat-timeout-ms").arg(ms.to_string());
        }
        if let Some(file) = &launch.checkpoint_file {
            cmd.arg("--checkpoint-file").arg(file);
        }
        if let Some(dir) = &launch.keep_checkpoints {
            cmd.arg("--keep-checkpoints").arg(dir);
        }
        // With no restarts nobody replaces a lost service: the run fails at once.
        let recovery = master
            .recovery_timeout_ms
            .or((launch.restarts == 0).then_some(0));
        if let Some(ms) = recovery {
            cmd.arg("--recovery-timeout-ms").arg(ms.to_string());
        }
        if let Some(factor) = launch.real_time {
            cmd.arg("--real-time").arg(factor.to_string());
        }
        if let Some(events) = launch.events.as_ref().filter(|_| !launch.resume) {
            cmd.arg("--events").arg(events);
        }
        if let Some(log) = &launch.event_log {
            cmd.arg("--event-log").arg(log);
        }
        cmd.arg("--report").arg(master_report(launch));
    } else {
        cmd.arg("--connect").arg(endpoint);
    }
    if launch.lowlatency {
        cmd.arg("--lowlatency");
    }
    stop_with_parent(&mut cmd);
    crate::placement::small_zenoh_runtime(&mut cmd, launch.lowlatency);
    if matches!(service, "plant-service" | "controller-service") {
        if let Some(cpu) = launch.cpu {
            crate::placement::pin_loop_command(&mut cmd, cpu);
        }
    } else if let Some(cpu) = launch.aux_cpu {
        crate::placement::pin_command(&mut cmd, cpu);
    }
    cmd.spawn()
        .with_context(|| match children.component(service) {
            Some(c) => format!(
                "starting {} for the {} component {}",
                c.python.display(),
                c.role,
                c.spec
            ),
            None => format!(
                "starting {} (build the workspace, or set SKIDSIM_BIN_DIR)",
                bin.display()
            ),
        })
}
