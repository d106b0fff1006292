//! A run's processes on hosts apart, for the tests that need them (`hosts.rs`, `nemesis.rs`):
//! the time-master, the plant, the controller, the trajectory and the recorder (`skidsim
//! record`) each in a network namespace of its own ([`netns`](super::netns)), with or without
//! routers (`skidsim router`), and this test process as their supervisor, restarting what the
//! time-master names lost as `skidsim run` does (docs/hosts.md).

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use serde_json::Value;
use skidsim_lockstep::network::{Mode, NetworkOptions};
use skidsim_protocol::keys::Keys;
use tempfile::TempDir;
use zenoh::Wait;

use super::netns::{net_or_skip, Host, Net};
use super::*;

/// Where the processes of a run are.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// Every process in one namespace, peers on its loopback.
    Loopback,
    /// Each process in a namespace of its own on one LAN, peers (no router).
    Namespaces,
    /// Each in a namespace of its own, all clients of one router.
    OneRouter,
    /// Two sites of clients, each behind its router.
    TwoRouters,
}

/// The run's processes, in start order; `injector` is the Python client's host.
pub const PROCESSES: [&str; 5] = [
    "time-master",
    "plant",
    "controller",
    "trajectory",
    "recorder",
];
pub const ROUTERS: [&str; 2] = ["router-a", "router-b"];
pub const PORT: u16 = 7447;

impl Layout {
    pub fn routers(self) -> usize {
        match self {
            Layout::Loopback | Layout::Namespaces => 0,
            Layout::OneRouter => 1,
            Layout::TwoRouters => 2,
        }
    }

    /// The site (its router's index, and its LAN's) of a process.
    pub fn site(self, process: &str) -> usize {
        match (self, process) {
            (Layout::TwoRouters, "controller" | "time-master" | "recorder") => 1,
            _ => 0,
        }
    }

    /// The routers' LAN, after the sites'.
    pub fn backbone(self) -> usize {
        self.routers()
    }
}

/// A run's processes on their hosts. Fields drop in order: the processes first, then their
/// files, then the network.
pub struct Deployment {
    pub layout: Layout,
    pub run_id: String,
    pub keys: Keys,
    pub scenario: PathBuf,
    pub credentials: Option<PathBuf>,
    pub master_args: Vec<String>,
    /// Lost instances (name, instance) already started again.
    pub replaced: BTreeSet<(String, u64)>,
    /// Why each of them was lost, as the time-master said.
    pub losses: Vec<String>,
    pub routers: Vec<Option<Guard>>,
    pub processes: BTreeMap<&'static str, Guard>,
    pub session: Option<zenoh::Session>,
    pub dir: TempDir,
    pub hosts: BTreeMap<String, Host>,
    pub net: Net,
}

/// A deployment of `layout` for a scenario shortened to `seconds`, or `None` (the test is
/// skipped) where no namespaces can be made.
pub fn deployment(test: &str, layout: Layout, seconds: f64, secured: bool) -> Option<Deployment> {
    let lans = match layout.routers() {
        0 => 1,
        routers => routers + 1,
    };
    let mut net = net_or_skip(test, lans)?;
    let dir = TempDir::new().unwrap();
    std::fs::create_dir(dir.path().join("logs")).unwrap();
    let mut hosts = BTreeMap::new();
    for (i, name) in ROUTERS.iter().take(layout.routers()).enumerate() {
        hosts.insert(name.to_string(), net.host(name, &[i, layout.backbone()]));
    }
    let machine = (layout == Layout::Loopback).then(|| net.host("machine", &[0]));
    for name in PROCESSES.iter().chain(&["injector"]) {
        let host = match &machine {
            Some(machine) => machine.clone(),
            None => net.host(name, &[layout.site(name)]),
        };
        hosts.insert(name.to_string(), host);
    }
    let credentials = secured.then(|| {
        make_credentials_with(
            &dir.path().join("credentials"),
            &["--routers", &ROUTERS.join(",")],
        )
    });
    static DEPLOYMENTS: AtomicUsize = AtomicUsize::new(0);
    let run_id = format!(
        "hosts-{}-{}",
        std::process::id(),
        DEPLOYMENTS.fetch_add(1, Ordering::Relaxed)
    );
    Some(Deployment {
        layout,
        keys: Keys::new(&run_id).unwrap(),
        run_id,
        scenario: shortened("paper.toml", seconds, dir.path()),
        dir,
        credentials,
        master_args: vec![],
        routers: vec![],
        processes: BTreeMap::new(),
        replaced: BTreeSet::new(),
        losses: vec![],
        session: None,
        hosts,
        net,
    })
}

/// Waits until `log` holds `line` (a readiness message) after its first `from` bytes, failing if
/// `guard` exits first.
pub fn wait_for_line(guard: &mut Guard, log: &Path, from: usize, line: &str, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if text.get(from..).is_some_and(|t| t.contains(line)) {
            return;
        }
        if let Some(status) = guard.0.try_wait().unwrap() {
            panic!(
                "{} exited ({status}) before `{line}`:\n{text}",
                log.display()
            );
        }
        assert!(
            Instant::now() < deadline,
            "no `{line}` in {} within {timeout:?}:\n{text}",
            log.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

impl Deployment {
    pub fn host(&self, name: &str) -> &Host {
        &self.hosts[name]
    }

    pub fn log(&self, name: &str) -> PathBuf {
        self.dir.path().join("logs").join(format!("{name}.log"))
    }

    pub fn out(&self) -> PathBuf {
        self.dir.path().join("out")
    }

    /// The address of a host on its site (the first of its LANs).
    pub fn addr(&self, name: &str) -> &str {
        match self.layout {
            Layout::Loopback => "127.0.0.1",
            _ => &self.host(name).addrs[0],
        }
    }

    /// The endpoint of the router of `site` on its site's LAN, or on the routers' LAN.
    pub fn router_endpoint(&self, site: usize, backbone: bool) -> String {
        let addrs = &self.host(ROUTERS[site]).addrs;
        format!("tcp/{}:{PORT}", addrs[usize::from(backbone)])
    }

    /// How `name` joins the network: a client of its router, or a peer that connects to the
    /// time-master (which listens at a known port).
    pub fn network_args(&self, name: &str) -> Vec<String> {
        let mut args = if self.layout.routers() > 0 {
            vec![
                "--zenoh-mode".into(),
                "client".into(),
                "--connect".into(),
                self.router_endpoint(self.layout.site(name), false),
            ]
        } else if name == "time-master" {
            vec!["--listen".into(), format!("tcp/{}:{PORT}", self.addr(name))]
        } else {
            vec![
                "--listen".into(),
                format!("tcp/{}:0", self.addr(name)),
                "--connect".into(),
                format!("tcp/{}:{PORT}", self.addr("time-master")),
            ]
        };
        if let Some(dir) = &self.credentials {
            args.push("--credentials".into());
            args.push(dir.join(name).display().to_string());
        }
        args
    }

    /// Starts `program` with `args` on `name`'s host, its output appended to `name`'s log.
    /// Every process gets Zenoh's own runtime: behind a router, the small one `skidsim run`
    /// gives the services (tx handed to the rx threads) stalled the controller (docs/hosts.md).
    pub fn spawn(&self, name: &str, program: &Path, args: &[String]) -> Guard {
        let log = File::options()
            .create(true)
            .append(true)
            .open(self.log(name))
            .unwrap();
        let child = self
            .host(name)
            .command(program)
            .env_remove("ZENOH_RUNTIME")
            .args(args)
            .stdin(Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .unwrap();
        Guard(child)
    }

    /// Starts router `site` and waits until it listens.
    pub fn start_router(&mut self, site: usize) {
        let name = ROUTERS[site];
        let mut args = vec![
            "router".to_string(),
            "--listen".into(),
            format!(
                "{},{}",
                self.router_endpoint(site, false),
                self.router_endpoint(site, true)
            ),
        ];
        if site > 0 {
            args.push("--connect".into());
            args.push(self.router_endpoint(0, true));
        }
        if let Some(dir) = &self.credentials {
            args.push("--credentials".into());
            args.push(dir.join(name).display().to_string());
        }
        // The line of this start, not of one before it.
        let from = std::fs::metadata(self.log(name)).map_or(0, |m| m.len() as usize);
        let mut guard = self.spawn(name, Path::new(env!("CARGO_BIN_EXE_skidsim")), &args);
        let ready = format!("listening on {}", self.router_endpoint(site, false));
        wait_for_line(
            &mut guard,
            &self.log(name),
            from,
            &ready,
            Duration::from_secs(30),
        );
        if self.routers.len() <= site {
            self.routers.resize_with(site + 1, || None);
        }
        self.routers[site] = Some(guard);
    }

    pub fn start_process(&mut self, name: &'static str) {
        let (program, mut args) = match name {
            "time-master" => {
                let mut args: Vec<String> = vec![
                    "--scenario".into(),
                    self.scenario.display().to_string(),
                    "--event-log".into(),
                    self.dir.path().join("events.json").display().to_string(),
                    "--join-timeout".into(),
                    "60".into(),
                ];
                args.extend(self.master_args.iter().cloned());
                (service_binary("time-master"), args)
            }
            "recorder" => (
                PathBuf::from(env!("CARGO_BIN_EXE_skidsim")),
                vec![
                    "record".into(),
                    "--out".into(),
                    self.out().display().to_string(),
                    "--quiet".into(),
                    "--join-timeout".into(),
                    "60".into(),
                ],
            ),
            service => (
                service_binary(&format!("{service}-service")),
                vec!["--join-timeout".into(), "60".into()],
            ),
        };
        args.extend(["--run-id".to_string(), self.run_id.clone()]);
        args.extend(self.network_args(name));
        let guard = self.spawn(name, &program, &args);
        self.processes.insert(name, guard);
    }

    /// Starts the routers, then the run's processes, and opens this test's own session.
    pub fn start(&mut self) {
        self.start_routers();
        self.start_processes();
        self.open_session();
    }

    pub fn start_routers(&mut self) {
        for site in 0..self.layout.routers() {
            self.start_router(site);
        }
    }

    pub fn start_processes(&mut self) {
        for name in PROCESSES {
            self.start_process(name);
        }
    }

    /// This test's session: a client of the last router (the time-master's) on the routers'
    /// LAN, or a peer on the hosts' LAN; with credentials, the observer's. None on loopback: that
    /// is another namespace's.
    pub fn open_session(&mut self) {
        if self.layout == Layout::Loopback {
            return;
        }
        let lan = match self.layout.routers() {
            0 => 0,
            _ => self.layout.backbone(),
        };
        let here = self.net.join_here(lan);
        let network = match self.layout.routers() {
            0 => NetworkOptions {
                listen: vec![format!("tcp/{here}:0")],
                connect: vec![format!("tcp/{}:{PORT}", self.addr("time-master"))],
                ..NetworkOptions::default()
            },
            routers => NetworkOptions {
                connect: vec![self.router_endpoint(routers - 1, true)],
                mode: Mode::Client,
                ..NetworkOptions::default()
            },
        };
        let network = NetworkOptions {
            credentials: self.credentials.as_ref().map(|d| d.join("observer")),
            ..network
        };
        self.session = Some(zenoh::open(network.zenoh_config().unwrap()).wait().unwrap());
    }

    pub fn status(&self) -> Option<Value> {
        status_within(self.session.as_ref()?, &self.keys, Duration::from_secs(2))
    }

    /// Waits until the status satisfies `done`; fails with the logs after `timeout`.
    pub fn wait_status(
        &self,
        what: &str,
        timeout: Duration,
        done: impl Fn(&Value) -> bool,
    ) -> Value {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.status().filter(&done) {
                return status;
            }
            if Instant::now() > deadline {
                panic!(
                    "not {what} within {timeout:?} (status {:?}):\n{}",
                    self.status(),
                    self.logs()
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Waits until every participant is past step `step` (so a checkpoint there is complete).
    pub fn wait_past(&self, step: u64) {
        self.wait_status(&format!("past step {step}"), RUN_TIMEOUT, |s| {
            s["phase"] == "running"
                && s["participants"].as_array().is_some_and(|p| {
                    p.len() == 4
                        && p.iter()
                            .all(|p| p["progress"]["next_step"].as_u64() > Some(step))
                })
        });
    }

    /// Whether `name`'s process has exited.
    pub fn exited(&mut self, name: &str) -> bool {
        self.processes
            .get_mut(name)
            .is_none_or(|g| g.0.try_wait().unwrap().is_some())
    }

    /// The tail of every log, for a failure's message.
    pub fn logs(&self) -> String {
        let mut text = format!("{:?} on {}\n", self.layout, self.net.describe());
        for name in ROUTERS.iter().chain(&PROCESSES).chain(&["injector"]) {
            let log = std::fs::read_to_string(self.log(name)).unwrap_or_default();
            let lines: Vec<&str> = log.lines().collect();
            let tail = lines[lines.len().saturating_sub(15)..].join("\n");
            text += &format!("--- {name}\n{tail}\n");
        }
        text
    }

    /// Supervises the run until the recorder exits, as `skidsim run` does: a service the
    /// time-master names lost is killed if still there and started again. Then waits for the
    /// others, checks that each exited 0, and returns the recorder's summary.json.
    pub fn finish(&mut self) -> Value {
        self.supervise(RUN_TIMEOUT, &mut |_| {})
            .unwrap_or_else(|why| panic!("{why}\n{}", self.logs()))
    }

    /// [`finish`](Self::finish), calling `meanwhile` between the supervisor's rounds (every
    /// 50 ms or so: it inflicts faults); why the run did not end well, if it did not. A lost
    /// service is started again only once its site's router runs, else it could not join.
    pub fn supervise(
        &mut self,
        within: Duration,
        meanwhile: &mut dyn FnMut(&mut Deployment),
    ) -> Result<Value, String> {
        let deadline = Instant::now() + within;
        let mut lost = vec![];
        loop {
            let recorder = self.processes.get_mut("recorder").unwrap();
            if let Some(status) = recorder.0.try_wait().unwrap() {
                if !status.success() {
                    return Err(format!("the recorder: {status}"));
                }
                break;
            }
            if Instant::now() > deadline {
                return Err(format!("no end within {within:?}"));
            }
            meanwhile(self);
            if let Some(now) = self
                .status()
                .filter(|s| s["phase"] == "recovering")
                .and_then(|s| s["lost"].as_array().cloned())
            {
                lost = now;
            }
            let mut waiting = vec![];
            for entry in lost.drain(..) {
                let name = entry["name"].as_str().unwrap_or_default().to_string();
                let instance = entry["instance"].as_u64().unwrap_or_default();
                let Some(name) = PROCESSES
                    .into_iter()
                    .find(|p| *p == name && *p != "recorder" && *p != "time-master")
                else {
                    return Err(format!("{name} was lost: {}", entry["why"]));
                };
                // Still announced once replaced: the replacement has not joined yet. As
                // `skidsim run` does, one that exited before it could is started again.
                let again = self.replaced.contains(&(name.to_string(), instance));
                if again && !self.exited(name) {
                    continue;
                }
                let site = self.layout.site(name);
                if self.layout.routers() > 0 && self.routers.get(site).is_none_or(Option::is_none) {
                    waiting.push(entry);
                    continue;
                }
                if again {
                    eprintln!("supervisor: {name}'s replacement exited before it joined, starting it again");
                } else {
                    self.replaced.insert((name.to_string(), instance));
                    self.losses.push(format!("{name}: {}", entry["why"]));
                    eprintln!("supervisor: {name} lost, starting it again");
                }
                self.processes.remove(name);
                self.start_process(name);
            }
            lost = waiting;
            std::thread::sleep(Duration::from_millis(50));
        }
        for name in PROCESSES {
            let status = self
                .processes
                .get_mut(name)
                .unwrap()
                .wait_timeout(Duration::from_secs(30));
            if !status.success() {
                return Err(format!("{name}: {status}"));
            }
        }
        // The recorder keeps the scenario the time-master sent, as `skidsim run` keeps its own.
        let scenario = std::fs::read_to_string(self.out().join("scenario.toml"))
            .map_err(|e| format!("scenario.toml: {e}"))?;
        if let Err(e) = skidsim_scenario::parse(&scenario) {
            return Err(format!("scenario.toml: {e}"));
        }
        let text = std::fs::read_to_string(self.out().join("summary.json"))
            .map_err(|e| format!("summary.json: {e}"))?;
        serde_json::from_str(&text).map_err(|e| format!("summary.json: {e}"))
    }
}

/// The run's digest, checked against the in-process one; returns the summary.
pub fn run_to_the_in_process_digest(d: &mut Deployment) -> Value {
    let summary = d.finish();
    assert_the_in_process_digest(d, &summary);
    summary
}

/// A completed run's summary with the in-process digest of its scenario (the logs on failure).
pub fn assert_the_in_process_digest(d: &Deployment, summary: &Value) {
    assert_eq!(summary["completed"], true, "{summary}");
    assert_eq!(
        summary["digest"].as_str(),
        Some(in_process_digest(&d.scenario).as_str()),
        "{}",
        d.logs()
    );
}

/// The first checkpoint's step of a deployment's scenario.
pub fn first_checkpoint(d: &Deployment) -> u64 {
    let checkpoint = skidsim_scenario::load(&d.scenario)
        .unwrap()
        .checkpoint_every;
    assert!(checkpoint > 0);
    checkpoint
}
