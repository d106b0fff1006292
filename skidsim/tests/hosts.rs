//! Hosts apart (docs/hosts.md): the time-master, the plant, the controller, the trajectory and
//! the recorder (`skidsim record`) each in a Linux network namespace of its own, as two sites
//! joined by two routers (`skidsim router`): the plant and the trajectory behind router A, the
//! controller, the time-master and the recorder behind router B. Each site is a LAN of its own
//! and the routers' link a third, so the only way between the sites is through both routers.
//! The services are clients of their site's router (`--zenoh-mode client`); this test's own
//! session, which reads the status and forges messages, is a client of router B on the routers'
//! LAN.
//!
//! The paper's run, shortened, gives the in-process digest, plain and secured (the forgeries
//! are rejected by the participants in the plain run and never reach them in the secured one:
//! the access control holds through routers); a Python client on a sixth host injects a terrain
//! change and the run equals the in-process replay of its event log; a host cut off for 2 s and a
//! router killed and started again each end as a lost service does (docs/faults.md): this test,
//! as the supervisor, starts the lost services again and the run recovers from its checkpoint to
//! the digest of the run without the fault.
//!
//! Needs root (network namespaces; without it each test says it was skipped, and in CI it
//! fails), `ip` (iproute2) and the service binaries beside `skidsim`. The tests take turns: each
//! builds its own network, and runs at once on two CPUs would time out each other's heartbeats.
//! `cost_of_hosts_apart` (ignored; run it with `-- --ignored --nocapture`) measures what the
//! routers cost (docs/hosts.md).

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde_json::Value;
use skidsim_lockstep::network::{Mode, NetworkOptions};
use skidsim_protocol::keys::Keys;
use skidsim_protocol::wire::Topic;
use tempfile::TempDir;
use zenoh::Wait;

mod common;

use common::netns::{net_or_skip, Host, Net};
use common::*;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// Where the processes of a run are.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Layout {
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
const PROCESSES: [&str; 5] = [
    "time-master",
    "plant",
    "controller",
    "trajectory",
    "recorder",
];
const ROUTERS: [&str; 2] = ["router-a", "router-b"];
const PORT: u16 = 7447;

impl Layout {
    fn routers(self) -> usize {
        match self {
            Layout::Loopback | Layout::Namespaces => 0,
            Layout::OneRouter => 1,
            Layout::TwoRouters => 2,
        }
    }

    /// The site (its router's index, and its LAN's) of a process.
    fn site(self, process: &str) -> usize {
        match (self, process) {
            (Layout::TwoRouters, "controller" | "time-master" | "recorder") => 1,
            _ => 0,
        }
    }

    /// The routers' LAN, after the sites'.
    fn backbone(self) -> usize {
        self.routers()
    }
}

/// A run's processes on their hosts. Fields drop in order: the processes first, then their
/// files, then the network.
struct Deployment {
    layout: Layout,
    run_id: String,
    keys: Keys,
    scenario: PathBuf,
    credentials: Option<PathBuf>,
    master_args: Vec<String>,
    /// Lost instances (name, instance) already started again.
    replaced: BTreeSet<(String, u64)>,
    /// Why each of them was lost, as the time-master said.
    losses: Vec<String>,
    routers: Vec<Option<Guard>>,
    processes: BTreeMap<&'static str, Guard>,
    session: Option<zenoh::Session>,
    dir: TempDir,
    hosts: BTreeMap<String, Host>,
    net: Net,
}

/// A deployment of `layout` for a scenario shortened to `seconds`, or `None` (the test is
/// skipped) where no namespaces can be made.
fn deployment(test: &str, layout: Layout, seconds: f64, secured: bool) -> Option<Deployment> {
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
    let run_id = format!("hosts-{}", std::process::id());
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
fn wait_for_line(guard: &mut Guard, log: &Path, from: usize, line: &str, timeout: Duration) {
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
    fn host(&self, name: &str) -> &Host {
        &self.hosts[name]
    }

    fn log(&self, name: &str) -> PathBuf {
        self.dir.path().join("logs").join(format!("{name}.log"))
    }

    fn out(&self) -> PathBuf {
        self.dir.path().join("out")
    }

    /// The address of a host on its site (the first of its LANs).
    fn addr(&self, name: &str) -> &str {
        match self.layout {
            Layout::Loopback => "127.0.0.1",
            _ => &self.host(name).addrs[0],
        }
    }

    /// The endpoint of the router of `site` on its site's LAN, or on the routers' LAN.
    fn router_endpoint(&self, site: usize, backbone: bool) -> String {
        let addrs = &self.host(ROUTERS[site]).addrs;
        format!("tcp/{}:{PORT}", addrs[usize::from(backbone)])
    }

    /// How `name` joins the network: a client of its router, or a peer that connects to the
    /// time-master (which listens at a known port).
    fn network_args(&self, name: &str) -> Vec<String> {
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
    fn spawn(&self, name: &str, program: &Path, args: &[String]) -> Guard {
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
    fn start_router(&mut self, site: usize) {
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

    fn start_process(&mut self, name: &'static str) {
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
    fn start(&mut self) {
        self.start_routers();
        self.start_processes();
        self.open_session();
    }

    fn start_routers(&mut self) {
        for site in 0..self.layout.routers() {
            self.start_router(site);
        }
    }

    fn start_processes(&mut self) {
        for name in PROCESSES {
            self.start_process(name);
        }
    }

    /// This test's session: a client of the last router (the time-master's) on the routers'
    /// LAN, or a peer on the hosts' LAN; with credentials, the observer's. None on loopback: that
    /// is another namespace's.
    fn open_session(&mut self) {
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

    fn status(&self) -> Option<Value> {
        status_within(self.session.as_ref()?, &self.keys, Duration::from_secs(2))
    }

    /// Waits until the status satisfies `done`; fails with the logs after `timeout`.
    fn wait_status(&self, what: &str, timeout: Duration, done: impl Fn(&Value) -> bool) -> Value {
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
    fn wait_past(&self, step: u64) {
        self.wait_status(&format!("past step {step}"), RUN_TIMEOUT, |s| {
            s["phase"] == "running"
                && s["participants"].as_array().is_some_and(|p| {
                    p.len() == 4
                        && p.iter()
                            .all(|p| p["progress"]["next_step"].as_u64() > Some(step))
                })
        });
    }

    /// The tail of every log, for a failure's message.
    fn logs(&self) -> String {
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
    fn finish(&mut self) -> Value {
        let deadline = Instant::now() + RUN_TIMEOUT;
        loop {
            let recorder = self.processes.get_mut("recorder").unwrap();
            if let Some(status) = recorder.0.try_wait().unwrap() {
                assert!(status.success(), "the recorder: {status}\n{}", self.logs());
                break;
            }
            assert!(Instant::now() < deadline, "no end:\n{}", self.logs());
            let lost = self
                .status()
                .filter(|s| s["phase"] == "recovering")
                .and_then(|s| s["lost"].as_array().cloned())
                .unwrap_or_default();
            for lost in lost {
                let name = lost["name"].as_str().unwrap().to_string();
                let instance = lost["instance"].as_u64().unwrap();
                if self.replaced.insert((name.clone(), instance)) {
                    self.losses.push(format!("{name}: {}", lost["why"]));
                    let name = PROCESSES
                        .into_iter()
                        .find(|p| *p == name && *p != "recorder" && *p != "time-master")
                        .unwrap_or_else(|| panic!("{name} was lost:\n{}", self.logs()));
                    eprintln!("supervisor: {name} lost, starting it again");
                    self.processes.remove(name);
                    self.start_process(name);
                }
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        for name in PROCESSES {
            let status = self
                .processes
                .get_mut(name)
                .unwrap()
                .wait_timeout(Duration::from_secs(30));
            assert!(status.success(), "{name}: {status}\n{}", self.logs());
        }
        // The recorder keeps the scenario the time-master sent, as `skidsim run` keeps its own.
        let scenario = std::fs::read_to_string(self.out().join("scenario.toml")).unwrap();
        assert!(skidsim_scenario::parse(&scenario).is_ok(), "{scenario}");
        let text = std::fs::read_to_string(self.out().join("summary.json")).unwrap();
        serde_json::from_str(&text).unwrap()
    }

    /// Round trips (ns) of a sample-sized message between a ping on the plant's host and a pong
    /// on the controller's, linked as the run's processes are (`mode` for those behind routers).
    fn round_trips(&self, count: usize, mode: Mode) -> Vec<u64> {
        let skidsim = Path::new(env!("CARGO_BIN_EXE_skidsim"));
        let run = vec![
            "--run-id".to_string(),
            format!("ping-{}", std::process::id()),
        ];
        let mode_args = vec!["--zenoh-mode".to_string(), mode.zenoh_name().to_string()];
        let link = |name: &str| -> Vec<String> {
            match self.layout.routers() {
                0 if name == "plant" => {
                    vec!["--listen".into(), format!("tcp/{}:{PORT}", self.addr(name))]
                }
                0 => vec![
                    "--connect".into(),
                    format!("tcp/{}:{PORT}", self.addr("plant")),
                ],
                _ => {
                    let router = self.router_endpoint(self.layout.site(name), false);
                    [vec!["--connect".into(), router], mode_args.clone()].concat()
                }
            }
        };
        let ping_args = [
            vec!["ping".into(), "--size".into(), SAMPLE_BYTES.to_string()],
            vec!["--count".into(), count.to_string()],
            run.clone(),
            link("plant"),
        ]
        .concat();
        let pong_args = [vec!["pong".into()], run, link("controller")].concat();
        let _pong = self.spawn("controller", skidsim, &pong_args);
        // Into a file: the round trips are more than a pipe holds before the ping would wait.
        let path = self.dir.path().join("round-trips.json");
        let mut ping = Guard(
            self.host("plant")
                .command(skidsim)
                .args(&ping_args)
                .env_remove("ZENOH_RUNTIME")
                .stdin(Stdio::null())
                .stdout(File::create(&path).unwrap())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap(),
        );
        let status = ping.wait_timeout(Duration::from_secs(120));
        let (_, stderr) = ping.take_output();
        assert!(
            status.success(),
            "ping: {status}\n{stderr}\n{}",
            self.logs()
        );
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
    }

    /// Puts junk on the plant's and the controller's data keys from this test's session: a
    /// participant that gets it rejects it as undecodable.
    fn forge(&self) {
        let session = self.session.as_ref().unwrap();
        for topic in [Topic::State, Topic::Control] {
            for _ in 0..20 {
                session
                    .put(self.keys.data(topic), vec![0xff, 0x00, 0x13])
                    .wait()
                    .unwrap();
            }
        }
    }
}

/// The run's digest, checked against the in-process one; returns the summary.
fn run_to_the_in_process_digest(d: &mut Deployment) -> Value {
    let summary = d.finish();
    assert_eq!(summary["completed"], true, "{summary}");
    assert_eq!(
        summary["digest"].as_str(),
        Some(in_process_digest(&d.scenario).as_str()),
        "{}",
        d.logs()
    );
    summary
}

#[test]
fn services_through_two_routers_give_the_in_process_digest() {
    let _turn = one_at_a_time();
    let test = "services_through_two_routers_give_the_in_process_digest";
    let Some(mut d) = deployment(test, Layout::TwoRouters, 20.0, false) else {
        return;
    };
    d.start();
    d.wait_past(1);
    d.forge();
    let summary = run_to_the_in_process_digest(&mut d);
    // Plain: the junk reached the participants through both routers, and they refused it.
    assert!(rejections(&summary) > 0, "{}", summary["network"]);
}

#[test]
fn a_secured_run_through_two_routers_keeps_its_access_control() {
    let _turn = one_at_a_time();
    let test = "a_secured_run_through_two_routers_keeps_its_access_control";
    let Some(mut d) = deployment(test, Layout::TwoRouters, 20.0, true) else {
        return;
    };
    d.start();
    d.wait_past(1);
    d.forge();
    let summary = run_to_the_in_process_digest(&mut d);
    assert_eq!(summary["network"]["secured"], true);
    // The observer may not put data: router A dropped its junk, nothing reached a participant.
    assert_eq!(rejections(&summary), 0, "{}", summary["network"]);
}

/// The run in which a Python client on a sixth host (a client of router A) injects a terrain
/// change, once the run has started: the run gives the digest of the in-process replay of its
/// event log (`skidsim run --in-process SCENARIO --events LOG`).
#[test]
fn a_python_client_on_a_sixth_host_injects_and_the_event_log_replays_in_process() {
    let _turn = one_at_a_time();
    let test = "a_python_client_on_a_sixth_host_injects_and_the_event_log_replays_in_process";
    let python = repo().join(".venv/bin/python");
    if !python.exists() {
        assert!(
            std::env::var_os("CI").is_none(),
            "{} is missing (scripts/test makes it)",
            python.display()
        );
        use std::io::Write;
        let skipped = format!("SKIPPED, NOT PASSED: {test}: no {}", python.display());
        let _ = writeln!(std::io::stderr(), "{skipped}");
        return;
    }
    let Some(mut d) = deployment(test, Layout::TwoRouters, 20.0, false) else {
        return;
    };
    // Paced, so that the client finds the run still going.
    d.master_args = vec!["--real-time".into(), "2".into()];
    d.start();
    let script = "import sys\n\
                  from skidsim import Run\n\
                  with Run(sys.argv[1], sys.argv[2], mode=\"client\", query_timeout=30.0) as run:\n\
                  \x20   run.wait_started(timeout=60.0)\n\
                  \x20   print(run.inject_terrain(0.6, 0.4))\n";
    let mut client = Guard(
        d.host("injector")
            .command(&python)
            .args(["-c", script, &d.run_id, &d.router_endpoint(0, false)])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let status = client.wait_timeout(Duration::from_secs(120));
    let (stdout, stderr) = client.take_output();
    assert!(
        status.success(),
        "the client: {status}\n{stderr}\n{}",
        d.logs()
    );
    let step: u64 = stdout.trim().parse().unwrap();
    let summary = d.finish();
    assert_eq!(summary["completed"], true, "{summary}");

    let log = d.dir.path().join("events.json");
    let events: Value = serde_json::from_str(&std::fs::read_to_string(&log).unwrap()).unwrap();
    assert!(
        events
            .as_array()
            .unwrap()
            .iter()
            .any(|e| e["step"] == step && e["event"]["Terrain"]["a1"] == 0.6),
        "the injection at step {step} is not in the log: {events}"
    );
    let replay = d.dir.path().join("replay");
    let out = Command::new(env!("CARGO_BIN_EXE_skidsim"))
        .args(["run", "--in-process", "--quiet"])
        .arg(&d.scenario)
        .arg("--events")
        .arg(&log)
        .arg("--out")
        .arg(&replay)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let replayed: Value =
        serde_json::from_str(&std::fs::read_to_string(replay.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["digest"], replayed["digest"], "{}", d.logs());
    // The injection changed the run.
    assert_ne!(
        summary["digest"].as_str(),
        Some(in_process_digest(&d.scenario).as_str())
    );
}

/// The first checkpoint's step of a deployment's scenario.
fn first_checkpoint(d: &Deployment) -> u64 {
    let checkpoint = skidsim_scenario::load(&d.scenario)
        .unwrap()
        .checkpoint_every;
    assert!(checkpoint > 0);
    checkpoint
}

/// The plant's host cut off its LAN (its link down) for 2 s, once the first checkpoint is
/// complete: its heartbeats stop, the time-master counts it as hung, this test starts it again,
/// and the run goes back to the checkpoint and ends with the digest of the run without the fault.
#[test]
fn a_host_cut_off_for_two_seconds_is_lost_and_the_run_recovers_from_its_checkpoint() {
    let _turn = one_at_a_time();
    let test = "a_host_cut_off_for_two_seconds_is_lost_and_the_run_recovers_from_its_checkpoint";
    let Some(mut d) = deployment(test, Layout::TwoRouters, 30.0, false) else {
        return;
    };
    d.start();
    d.wait_past(first_checkpoint(&d) + 500);
    let plant = d.host("plant").clone();
    plant.set_linked(false);
    // The fault itself lasts 2 s.
    std::thread::sleep(Duration::from_secs(2));
    plant.set_linked(true);
    run_to_the_in_process_digest(&mut d);
    eprintln!("{test}: lost {:?}", d.losses);
    assert_eq!(
        d.replaced
            .iter()
            .map(|(n, _)| n.as_str())
            .collect::<Vec<_>>(),
        ["plant"],
        "{:?}",
        d.losses
    );
}

/// Router A (the plant's and the trajectory's) killed once the first checkpoint is complete:
/// the plant and the trajectory lose the time-master and stop, the time-master counts them as
/// vanished; router A is started again, then this test starts them again, and the run goes back
/// to the checkpoint and ends with the digest of the run without the fault.
#[test]
fn a_router_killed_and_started_again_loses_its_site_and_the_run_recovers() {
    let _turn = one_at_a_time();
    let test = "a_router_killed_and_started_again_loses_its_site_and_the_run_recovers";
    let Some(mut d) = deployment(test, Layout::TwoRouters, 30.0, false) else {
        return;
    };
    d.start();
    d.wait_past(first_checkpoint(&d) + 500);
    drop(d.routers[0].take());
    d.wait_status(
        "recovering with the plant and the trajectory lost",
        Duration::from_secs(30),
        |s| {
            let lost: Vec<&str> = s["lost"]
                .as_array()
                .map(|l| l.iter().filter_map(|l| l["name"].as_str()).collect())
                .unwrap_or_default();
            s["phase"] == "recovering" && lost.contains(&"plant") && lost.contains(&"trajectory")
        },
    );
    d.start_router(0);
    run_to_the_in_process_digest(&mut d);
    eprintln!("{test}: lost {:?}", d.losses);
    let replaced: BTreeSet<&str> = d.replaced.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        replaced,
        BTreeSet::from(["plant", "trajectory"]),
        "{:?}",
        d.losses
    );
}

/// The plant's encoded state message, the sample of each step's round trip (`skidsim bench`'s
/// `message_bytes`).
const SAMPLE_BYTES: usize = 275;

/// What hosts apart cost: in one sitting, for each layout, round trips before and after the
/// paper's run and the run's steps per second (docs/hosts.md, "The cost").
#[test]
#[ignore = "a measurement: cargo test --release -p skidsim --test hosts -- --ignored --nocapture"]
fn cost_of_hosts_apart() {
    let _turn = one_at_a_time();
    let round_trips: usize = std::env::var("SKIDSIM_COST_ROUND_TRIPS")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(20_000);
    let seconds: f64 = std::env::var("SKIDSIM_COST_SECONDS")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(100.0);
    let us = |mut rtts: Vec<u64>| {
        rtts.sort_unstable();
        let mean = rtts.iter().sum::<u64>() as f64 / rtts.len() as f64 / 1e3;
        (mean, rtts[rtts.len() / 2] as f64 / 1e3)
    };
    println!("| layout | steps/s | round trip mean / median (µs) | 1 / mean (steps/s) | ratio |");
    println!("|---|---|---|---|---|");
    for layout in [
        Layout::Loopback,
        Layout::Namespaces,
        Layout::OneRouter,
        Layout::TwoRouters,
    ] {
        let Some(mut d) = deployment("cost_of_hosts_apart", layout, seconds, false) else {
            return;
        };
        d.start_routers();
        let mut rtts = d.round_trips(round_trips / 2, Mode::Client);
        d.start_processes();
        let summary = run_to_the_in_process_digest(&mut d);
        rtts.extend(d.round_trips(round_trips / 2, Mode::Client));
        let rate = summary["steps_per_second"].as_f64().unwrap();
        let (mean, median) = us(rtts);
        println!(
            "| {layout:?} | {rate:.0} | {mean:.1} / {median:.1} | {:.0} | {:.2} |",
            1e6 / mean,
            rate * mean * 1e-6
        );
        if layout == Layout::TwoRouters {
            let (mean, median) = us(d.round_trips(round_trips / 2, Mode::Peer));
            println!("| {layout:?}, ping and pong peers of their routers | | {mean:.1} / {median:.1} | {:.0} | |", 1e6 / mean);
        }
    }
}
