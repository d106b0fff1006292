//! The child processes of a local run: started, placed, watched, restarted when lost, faulted
//! on purpose, and killed when dropped.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use skidsim_lockstep::network::free_loopback_port;

use crate::components::{self, PythonComponent};
use crate::launch::{join_timeout, master_report, Launch};
use crate::placement;
use crate::process_faults::{ProcessFault, ProcessFaultKind};
use crate::run_status;
use crate::service_binaries::{identity, SERVICES};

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
    /// No child yet, for a run of `scenario` under the id `run` whose time-master waits for
    /// `participants`.
    pub fn new(launch: &Launch, run: &str, scenario: &Path, participants: String) -> Children {
        Children {
            children: Vec::new(),
            launch: launch.clone(),
            run: run.to_string(),
            endpoint: String::new(),
            scenario: scenario.to_path_buf(),
            participants,
            restarted: Default::default(),
        }
    }

    /// The time-master's endpoint, once it was started.
    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    /// Where the children's logs go.
    pub fn log_dir(&self) -> &Path {
        &self.launch.log_dir
    }

    /// The first child that exited with a failure, or before the end, and its status.
    pub fn exited_early(&mut self) -> Option<(&'static str, ExitStatus)> {
        self.children
            .iter_mut()
            .find_map(|(name, child)| match child.try_wait() {
                Ok(Some(status)) if !status.success() => Some((*name, status)),
                _ => None,
            })
    }

    /// How `service` exited, once it has.
    pub fn exited(&mut self, service: &str) -> Option<ExitStatus> {
        let (_, child) = self.children.iter_mut().find(|(n, _)| *n == service)?;
        child.try_wait().ok().flatten()
    }

    /// The Python component started in the place of `service`, if any.
    fn component(&self, service: &str) -> Option<&PythonComponent> {
        self.launch.components.of(identity(service))
    }

    /// Where the component in the place of `service` reports a failure of its code.
    pub fn error_file(&self, service: &str) -> PathBuf {
        self.launch
            .log_dir
            .join(format!("{}.error", identity(service)))
    }

    /// The failure of its code the component in the place of `service` reported, if any: it
    /// ends the run, as the same code would fail the same way again after a restart.
    pub fn component_failure(&self, service: &str) -> Option<String> {
        self.component(service)
            .and_then(|_| components::failure(&self.error_file(service)))
    }

    pub fn start(&mut self, service: &'static str) -> anyhow::Result<()> {
        let child = spawn(service, self)?;
        self.children.retain(|(name, _)| *name != service);
        self.children.push((service, child));
        Ok(())
    }

    /// Starts the time-master on `port`, or on a free one, and waits until it listens. Another
    /// process may still bind a port found free before the time-master does: then the
    /// time-master exits at once, and is started again on another port (unless `port` was given).
    pub fn start_time_master(&mut self, port: Option<u16>) -> anyhow::Result<()> {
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
    pub fn restart(&mut self, service: &'static str, why: &str) -> anyhow::Result<()> {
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
        if let Some(out) = &self.launch.status_in {
            run_status::update(out, |s| {
                s.restarts.insert(service.to_string(), count);
            })?;
        }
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
    pub fn inflict(&mut self, fault: &ProcessFault) {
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
    pub fn set_aside(&mut self, service: &str) {
        self.children.retain(|(name, _)| *name != service);
    }

    /// Restarts in all.
    pub fn restarts(&self) -> u32 {
        self.restarted.values().sum()
    }

    /// Kills every child still running.
    pub fn kill_all(&mut self) {
        for (_, child) in &mut self.children {
            if let Ok(None) = child.try_wait() {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
    }

    /// Waits up to `grace` for every child to exit; returns the ones that failed or had to be killed.
    pub fn wait_all(&mut self, grace: Duration) -> Vec<String> {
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

/// Starts `service` (or the Python component in its place) for the run, its output appended to
/// its log.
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
    if service == SERVICES[0] {
        cmd.arg("--listen").arg(endpoint);
        time_master_args(&mut cmd, children);
    } else {
        cmd.arg("--connect").arg(endpoint);
    }
    if launch.lowlatency {
        cmd.arg("--lowlatency");
    }
    stop_with_parent(&mut cmd);
    place(&mut cmd, service, launch);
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

/// The time-master's flags: what it serves (a scenario, or a run to resume), whom it waits
/// for, its settings and its files.
fn time_master_args(cmd: &mut Command, children: &Children) {
    let launch = &children.launch;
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
    if let Some(kept) = &launch.keep_checkpoints {
        cmd.arg("--keep-checkpoints").arg(&kept.dir);
        if let Some(steps) = &kept.steps {
            let steps: Vec<String> = steps.iter().map(u64::to_string).collect();
            cmd.arg("--keep-steps").arg(steps.join(","));
        }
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
}

/// Where a service runs: the plant and the controller, the loop's critical path, on the loop's
/// CPU, the others beside it; each with Zenoh's runtime made small.
fn place(cmd: &mut Command, service: &str, launch: &Launch) {
    placement::small_zenoh_runtime(cmd, launch.lowlatency);
    if matches!(service, "plant-service" | "controller-service") {
        if let Some(cpu) = launch.cpu {
            placement::pin_loop_command(cmd, cpu);
        }
    } else if let Some(cpu) = launch.aux_cpu {
        placement::pin_command(cmd, cpu);
    }
}
