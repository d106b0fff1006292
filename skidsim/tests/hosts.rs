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
//! routers cost (docs/hosts.md). The deployment and its supervisor are `common/hosts.rs`, which
//! the nemesis (`nemesis.rs`) shares.

use std::collections::BTreeSet;
use std::fs::File;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde_json::Value;
use skidsim_lockstep::network::Mode;
use skidsim_protocol::wire::Topic;
use zenoh::Wait;

mod common;

use common::hosts::*;
use common::*;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

impl Deployment {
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

/// The trajectory's host cut off until the trajectory, found hung, has been started again there
/// and for `then` more, with `meanwhile` called on each round of the supervisor while it is cut
/// off; the run must end with the digest of the run without the fault. Returns the losses.
fn cut_off_while_replaced(
    test: &str,
    then: Duration,
    meanwhile: &mut dyn FnMut(&mut Deployment),
) -> Option<Vec<String>> {
    let mut d = deployment(test, Layout::TwoRouters, 30.0, false)?;
    d.start();
    d.wait_past(first_checkpoint(&d) + 500);
    d.host("trajectory").set_linked(false);
    let mut back_at = None;
    let mut cut = true;
    let ended = d.supervise(RUN_TIMEOUT, &mut |d| {
        if !cut || d.replaced.is_empty() {
            return;
        }
        meanwhile(d);
        if Instant::now() >= *back_at.get_or_insert_with(|| Instant::now() + then) {
            d.host("trajectory").set_linked(true);
            cut = false;
        }
    });
    let summary = ended.unwrap_or_else(|why| panic!("{why}\n{}", d.logs()));
    assert_the_in_process_digest(&d, &summary);
    eprintln!("{test}: lost {:?}", d.losses);
    Some(d.losses.clone())
}

/// A service started on a host whose link is down (the nemesis's run 19 of seed 7 started the
/// trajectory's replacement so): its Zenoh client finds no route to its router, keeps trying
/// (`lockstep/src/network.rs`), connects once the link is back 2 s later and joins.
#[test]
fn a_service_started_while_its_host_is_cut_off_joins_once_the_link_is_back() {
    let _turn = one_at_a_time();
    let test = "a_service_started_while_its_host_is_cut_off_joins_once_the_link_is_back";
    let Some(losses) = cut_off_while_replaced(test, Duration::from_secs(2), &mut |_| {}) else {
        return;
    };
    assert_eq!(losses.len(), 1, "{losses:?}");
    assert!(
        losses[0].starts_with("trajectory: ") && losses[0].contains("hung"),
        "{losses:?}"
    );
}

/// The trajectory's replacement killed before it could join (its host still cut off, as in
/// the nemesis's run 19 of seed 7): the loss is still announced with the old instance, so the
/// supervisor, seeing its replacement gone, starts another, which joins once the link is back.
#[test]
fn a_replacement_killed_before_it_joined_is_started_again() {
    let _turn = one_at_a_time();
    let test = "a_replacement_killed_before_it_joined_is_started_again";
    let mut killed = false;
    let Some(losses) = cut_off_while_replaced(test, Duration::from_secs(2), &mut |d| {
        if !killed {
            let replacement = d.processes.get_mut("trajectory").unwrap();
            replacement.0.kill().unwrap();
            replacement.0.wait().unwrap();
            killed = true;
        }
    }) else {
        return;
    };
    assert_eq!(losses.len(), 1, "one loss, replaced twice: {losses:?}");
    assert!(killed);
}

/// The controller stopped (SIGSTOP) while the run waits for the trajectory's replacement, which
/// cannot join until its host's link is back: the restore that follows finds the controller
/// silent, and it is lost after the heartbeat timeout, as while running (not only when its
/// Zenoh session's lease, 10 s, runs out), started again, and the run recovers.
#[test]
fn a_service_hung_while_the_run_restores_is_lost_by_its_heartbeat_and_replaced() {
    let _turn = one_at_a_time();
    let test = "a_service_hung_while_the_run_restores_is_lost_by_its_heartbeat_and_replaced";
    let mut stopped = false;
    let Some(losses) = cut_off_while_replaced(test, Duration::from_secs(2), &mut |d| {
        if !stopped {
            let pid = d.processes["controller"].0.id() as i32;
            // SAFETY: a signal to a process of this test's run.
            unsafe { libc::kill(pid, libc::SIGSTOP) };
            stopped = true;
        }
    }) else {
        return;
    };
    assert_eq!(losses.len(), 2, "{losses:?}");
    assert!(
        losses[1].starts_with("controller: ") && losses[1].contains("while restoring"),
        "{losses:?}"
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
