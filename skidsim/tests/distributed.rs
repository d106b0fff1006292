//! `skidsim run` over Zenoh: the four services as child processes, this test's `skidsim` as the
//! recorder. Determinism against the in-process runner, under load and beside another run;
//! hostile and malformed input; a refused protocol version; a crashed or hung service.
//!
//! Needs the service binaries beside `skidsim` (`cargo test --workspace` builds them).

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use skidsim_protocol::seal::unsealed;
use skidsim_protocol::wire::{
    decode, encode, Data, Header, JoinReply, JoinRequest, Role, StateSample, Topic,
    PROTOCOL_VERSION,
};
use tempfile::TempDir;
use zenoh::Wait;

mod common;

use common::*;

#[test]
fn both_paper_scenarios_give_the_in_process_digest() {
    for name in ["paper.toml", "paper-disturbed.toml"] {
        let (done, _dir) = run_distributed(&scenario(name), &[]);
        assert_eq!(done.summary["steps"], 100_000);
        assert_eq!(digest(&done), in_process_digest(&scenario(name)), "{name}");
    }
}

#[test]
fn repeated_runs_and_placements_give_the_same_digest() {
    let dir = TempDir::new().unwrap();
    let path = shortened("paper-disturbed.toml", 20.0, dir.path());
    let expected = in_process_digest(&path);
    for extra in [&[][..], &["--no-pin"], &["--lowlatency"]] {
        let (done, _d) = run_distributed(&path, extra);
        assert_eq!(digest(&done), expected, "with {extra:?}");
    }
}

#[test]
fn a_process_burning_a_core_does_not_change_the_digest() {
    let dir = TempDir::new().unwrap();
    let path = shortened("paper-disturbed.toml", 30.0, dir.path());
    let _burner = Guard(
        Command::new("sh")
            .args(["-c", "while :; do :; done"])
            .spawn()
            .unwrap(),
    );
    let (done, _d) = run_distributed(&path, &[]);
    assert_eq!(digest(&done), in_process_digest(&path));
}

#[test]
fn two_runs_at_once_do_not_disturb_each_other() {
    let dir = TempDir::new().unwrap();
    let a = shortened("paper.toml", 15.0, dir.path());
    let b = shortened("paper-disturbed.toml", 15.0, dir.path());
    let (out_a, out_b) = (dir.path().join("a"), dir.path().join("b"));
    let run_a = start_run(&a, &out_a, &["--no-pin"]);
    let run_b = start_run(&b, &out_b, &["--no-pin"]);
    let (done_a, done_b) = (finish(run_a, &out_a), finish(run_b, &out_b));
    assert!(
        done_a.status.success() && done_b.status.success(),
        "{}\n{}",
        done_a.stderr,
        done_b.stderr
    );
    assert_ne!(
        done_a.summary["network"]["run_id"],
        done_b.summary["network"]["run_id"]
    );
    assert_eq!(digest(&done_a), in_process_digest(&a));
    assert_eq!(digest(&done_b), in_process_digest(&b));
}

/// A hostile peer on loopback: during the run it sends, on the data keys, malformed bytes,
/// another protocol version, another run's id, an unexpected source, exact duplicates of what it
/// hears and samples from the past (bounded in count and time). The run completes with the
/// undisturbed digest and counts the rejections.
#[test]
fn hostile_and_malformed_samples_are_rejected_and_counted_and_change_nothing() {
    let dir = TempDir::new().unwrap();
    let path = shortened("paper.toml", 20.0, dir.path());
    let out = dir.path().join("out");
    let (run, port, run_id) = start_joinable_run(&path, &out, "hostile", &[]);

    let session = client_session(port);
    let keys = skidsim_protocol::keys::Keys::new(&run_id).unwrap();
    let heard = session
        .declare_subscriber(keys.data(Topic::State))
        .wait()
        .unwrap();
    let header = |protocol, run: &str, source: &str, step| Header {
        protocol,
        run: run.into(),
        source: source.into(),
        step,
        epoch: 0,
    };
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut sent = 0;
    while sent < 400 && Instant::now() < deadline {
        let Ok(Some(sample)) = heard.recv_timeout(Duration::from_millis(100)) else {
            continue;
        };
        let bytes = sample.payload().to_bytes().into_owned();
        // Its own junk comes back to it too: only the plant's samples are used.
        let Ok((h, Data::Sample(state))) =
            unsealed(&bytes).and_then(|m| decode::<Data<StateSample>>(m, &run_id))
        else {
            continue;
        };
        if h.source != "plant" || h.step < 3000 || h.step % 97 != 0 {
            continue;
        }
        let mut measured = state.measured;
        measured.zeta[0] = 1e3;
        measured.zeta[1] = -1e3;
        let past = Data::Sample(StateSample { measured, ..state });
        for (key, msg) in [
            (Topic::State, vec![0xff, 0x00, 0x13]),
            (Topic::Control, b"not bincode at all".to_vec()),
            (
                Topic::State,
                encode(
                    &header(PROTOCOL_VERSION + 1, &run_id, "plant", h.step + 1),
                    &past,
                ),
            ),
            (
                Topic::State,
                encode(
                    &header(PROTOCOL_VERSION, "another-run", "plant", h.step + 1),
                    &past,
                ),
            ),
            (
                Topic::State,
                encode(
                    &header(PROTOCOL_VERSION, &run_id, "mallory", h.step + 1),
                    &past,
                ),
            ),
            (Topic::State, bytes.clone()),
            (
                Topic::State,
                encode(
                    &header(PROTOCOL_VERSION, &run_id, "plant", h.step - 2000),
                    &past,
                ),
            ),
        ] {
            session.put(keys.data(key), msg).wait().unwrap();
            sent += 1;
        }
    }
    assert!(sent > 0, "the hostile peer heard no state sample");
    let done = finish(run, &out);
    assert!(done.status.success(), "{}", done.stderr);
    assert_eq!(digest(&done), in_process_digest(&path));
    let rejected: u64 = done.summary["network"]["rejected"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert!(
        rejected > 0,
        "no rejection counted: {}",
        done.summary["network"]
    );
}

#[test]
fn a_participant_of_another_protocol_version_is_refused_naming_both_versions() {
    let dir = TempDir::new().unwrap();
    let (port, run_id) = (free_port(), format!("versions-{}", std::process::id()));
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _master = Guard(
        Command::new(service_binary("time-master"))
            .args([
                "--run-id",
                &run_id,
                "--listen",
                &endpoint,
                "--join-timeout",
                "60",
                "--scenario",
            ])
            .arg(scenario("paper.toml"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let _ = dir;
    let session = client_session(port);
    let keys = skidsim_protocol::keys::Keys::new(&run_id).unwrap();
    let old = PROTOCOL_VERSION + 41;
    let request = encode(
        &Header {
            protocol: old,
            run: run_id.clone(),
            source: "plant".into(),
            step: 0,
            epoch: 0,
        },
        &JoinRequest {
            role: Role::Plant,
            blocking: false,
            instance: 1,
        },
    );
    let deadline = Instant::now() + Duration::from_secs(30);
    let reply = loop {
        assert!(Instant::now() < deadline, "the time-master never answered");
        let replies = session
            .get(keys.join())
            .payload(request.clone())
            .timeout(Duration::from_millis(500))
            .wait()
            .unwrap();
        if let Ok(reply) = replies.recv() {
            let bytes = reply
                .result()
                .expect("a reply, not an error")
                .payload()
                .to_bytes()
                .into_owned();
            break decode::<JoinReply>(&bytes, &run_id).unwrap().1;
        }
    };
    let JoinReply::Refused(why) = reply else {
        panic!("a participant of version {old} was accepted")
    };
    assert!(
        why.contains(&old.to_string()) && why.contains(&PROTOCOL_VERSION.to_string()),
        "{why}"
    );
}

/// Starts a long run without recovery (`--restarts 0`), waits until samples flow, signals one
/// service, and checks that the run fails within a few seconds naming it, with every recorded
/// sample kept. (tests/recovery.rs has the same faults with recovery.)
fn fault(service: &str, signal: i32, expect: &str) {
    let dir = TempDir::new().unwrap();
    let run_id = format!("fault-{service}-{}", std::process::id());
    let out = dir.path().join("out");
    let mut run = start_run(
        &scenario("paper.toml"),
        &out,
        &["--run-id", &run_id, "--restarts", "0"],
    );
    let csv = wait_for_samples(&mut run, &out);
    let pid = pid_of(service, &run_id).unwrap_or_else(|| panic!("{service} of {run_id} not found"));
    // SAFETY: sends a signal to a child process of this test.
    assert_eq!(unsafe { libc::kill(pid, signal) }, 0);
    let signalled = Instant::now();
    let status = run.wait_timeout(Duration::from_secs(30));
    let reaction = signalled.elapsed();
    if signal == libc::SIGSTOP {
        // SAFETY: resumes the stopped child so that the teardown can end it.
        unsafe { libc::kill(pid, libc::SIGCONT) };
    }
    let done = finish(run, &out);
    assert_eq!(status.code(), Some(1), "{}", done.stderr);
    assert!(reaction < Duration::from_secs(5), "took {reaction:?}");
    let error = done.summary["error"]
        .as_str()
        .unwrap_or_default()
        .to_string();
    assert!(
        error.contains(expect) && error.contains("step"),
        "error: {error}\nstderr: {}",
        done.stderr
    );
    let rows = std::fs::read_to_string(&csv).unwrap().lines().count() as u64 - 1;
    assert_eq!(
        rows,
        done.summary["steps"].as_u64().unwrap(),
        "every recorded sample is in samples.csv"
    );
    assert!(rows > 1000);
}

#[test]
fn a_killed_plant_fails_the_run_at_once_naming_it() {
    fault("plant-service", libc::SIGKILL, "plant");
}

#[test]
fn a_killed_controller_fails_the_run_at_once_naming_it() {
    fault("controller-service", libc::SIGKILL, "controller");
}

#[test]
fn a_hung_trajectory_is_detected_by_its_heartbeat() {
    fault("trajectory-service", libc::SIGSTOP, "trajectory");
}

/// An injection from a client that is not a federate lands where the time-master chooses
/// (here before the scenario's terrain change at 40 s, which is already waiting in every
/// participant's queue); the event log the master writes replays in-process to the same digest.
#[test]
fn a_live_injection_is_logged_and_replays_in_process_to_the_same_digest() {
    let dir = TempDir::new().unwrap();
    let path = scenario("paper.toml");
    let out = dir.path().join("out");
    let (run, port, run_id) = start_joinable_run(&path, &out, "inject", &[]);
    let session = client_session(port);
    let keys = skidsim_protocol::keys::Keys::new(&run_id).unwrap();
    let states = session
        .declare_subscriber(keys.data(Topic::StateRecord))
        .wait()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    while states
        .recv_timeout(Duration::from_millis(100))
        .unwrap()
        .is_none()
    {
        assert!(Instant::now() < deadline, "the run never started");
    }
    let request = br#"{"event": {"noise": {"channel": "eta1", "sigma": 0.2, "seed": 5}}}"#.to_vec();
    let replies = session
        .get(keys.inject())
        .payload(request)
        .timeout(Duration::from_secs(5))
        .wait()
        .unwrap();
    let reply: Value = serde_json::from_slice(
        &replies
            .recv()
            .unwrap()
            .result()
            .unwrap()
            .payload()
            .to_bytes(),
    )
    .unwrap();
    assert_eq!(reply["accepted"], true, "{reply}");
    let step = reply["step"].as_u64().unwrap();
    assert!(step < 40_000, "landed at {step}, after the terrain change");
    let done = finish(run, &out);
    assert!(done.status.success(), "{}", done.stderr);

    let replay = dir.path().join("replay");
    let output = Command::new(env!("CARGO_BIN_EXE_skidsim"))
        .args(["run", "--in-process", "--quiet", "--events"])
        .arg(out.join("events.json"))
        .arg("--out")
        .arg(&replay)
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let replayed: Value =
        serde_json::from_str(&std::fs::read_to_string(replay.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(replayed["digest"], done.summary["digest"]);
    assert_ne!(
        digest(&done),
        in_process_digest(&path),
        "the injection changed nothing"
    );
}

/// Faults of every kind (scenarios/paper-faults.toml): the distributed run gives the in-process
/// digest, twice, which differs from the unfaulted run's, and its summary lists the same fault
/// intervals with the same errors and losses.
#[test]
fn the_fault_scenario_gives_the_in_process_digest_and_summary() {
    let path = scenario("paper-faults.toml");
    let dir = TempDir::new().unwrap();
    let in_process = dir.path().join("in-process");
    let status = Command::new(env!("CARGO_BIN_EXE_skidsim"))
        .args(["run", "--in-process", "--quiet", "--out"])
        .arg(&in_process)
        .arg(&path)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    let expected: Value =
        serde_json::from_slice(&std::fs::read(in_process.join("summary.json")).unwrap()).unwrap();
    assert_ne!(
        expected["digest"],
        in_process_digest(&scenario("paper.toml"))
    );
    let faults = expected["faults"].as_array().unwrap();
    let kinds: Vec<&str> = faults.iter().map(|f| f["kind"].as_str().unwrap()).collect();
    for kind in [
        "link-delay",
        "link-loss",
        "sensor-stuck",
        "sensor-bias",
        "sensor-noise",
        "saturation",
        "drive-loss",
        "joint-limit",
    ] {
        assert!(kinds.contains(&kind), "{kind} not in {kinds:?}");
    }
    for _ in 0..2 {
        let (done, _d) = run_distributed(&path, &[]);
        assert_eq!(done.summary["digest"], expected["digest"]);
        assert_eq!(done.summary["faults"], expected["faults"]);
    }
}
