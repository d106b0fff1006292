//! Liveness under load (docs/faults.md, "Heartbeats"): runs with no restarts allowed
//! (`--restarts 0`), each with an observer reading every sample of every topic, a flood of
//! hostile data messages, and a thread that burns a core. Every run must complete with the
//! in-process digest: a heartbeat held up behind data would have a participant taken for hung.
//!
//! About four minutes, so not in the default test run:
//! `cargo test --release -p skidsim --test stress -- --ignored --nocapture`.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use skidsim_protocol::keys::Keys;
use skidsim_protocol::seal::unsealed;
use skidsim_protocol::wire::{decode_header_of_any_run, Topic};
use tempfile::TempDir;
use zenoh::Wait;

mod common;

use common::{client_session, finish, in_process_digest, repo, start_joinable_run};

const RUNS: usize = 10;
/// Hostile messages a second (junk and samples under a made-up tag, in turns).
const FLOOD_PER_SECOND: u64 = 2_000;

/// Reads every message of the run in a thread of its own, as a client's observer does.
fn observe(port: u16, run_id: &str, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    let run = run_id.to_string();
    std::thread::spawn(move || {
        let session = client_session(port);
        let all = format!("skidsim/{run}/**");
        let subscriber = session.declare_subscriber(all).wait().unwrap();
        let mut read = 0u64;
        while !stop.load(Ordering::Relaxed) {
            if let Ok(Some(s)) = subscriber.recv_timeout(Duration::from_millis(50)) {
                let frame = s.payload().to_bytes();
                if let Ok(message) = unsealed(&frame) {
                    let _ = decode_header_of_any_run(message);
                }
                read += 1;
            }
        }
        let _ = session.close().wait();
        read
    })
}

/// Sends [`FLOOD_PER_SECOND`] hostile messages to the run's data keys until stopped.
fn flood(port: u16, run_id: &str, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    let run = run_id.to_string();
    std::thread::spawn(move || {
        let session = client_session(port);
        let keys = Keys::new(&run).unwrap();
        let started = Instant::now();
        let mut sent = 0u64;
        while !stop.load(Ordering::Relaxed) {
            let due = started.elapsed().as_secs_f64() * FLOOD_PER_SECOND as f64;
            while (sent as f64) < due {
                let topic = [Topic::State, Topic::Control][sent as usize % 2];
                let junk = vec![0x03, 0x11, (sent % 256) as u8, 0xff, 0x00, 0x7f];
                session.put(keys.data(topic), junk).wait().unwrap();
                sent += 1;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let _ = session.close().wait();
        sent
    })
}

fn burn(stop: Arc<AtomicBool>) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let spins = AtomicU64::new(0);
        while !stop.load(Ordering::Relaxed) {
            spins.fetch_add(1, Ordering::Relaxed);
        }
    })
}

#[test]
#[ignore = "about four minutes: run with --ignored"]
fn runs_under_an_observer_a_flood_and_a_burnt_core_complete_without_restarts() {
    let scenario = repo().join("scenarios/paper.toml");
    let expected = in_process_digest(&scenario);
    let mut failures = Vec::new();
    for i in 0..RUNS {
        let dir = TempDir::new().unwrap();
        let out = dir.path().join("out");
        let started = Instant::now();
        let (run, port, run_id) =
            start_joinable_run(&scenario, &out, &format!("stress{i}"), &["--restarts", "0"]);
        let stop = Arc::new(AtomicBool::new(false));
        let burner = burn(stop.clone());
        let observer = observe(port, &run_id, stop.clone());
        let flooder = flood(port, &run_id, stop.clone());
        let done = finish(run, &out);
        stop.store(true, Ordering::Relaxed);
        burner.join().unwrap();
        let (read, sent) = (observer.join().unwrap(), flooder.join().unwrap());
        let ok = done.status.success() && done.summary["digest"] == expected.as_str();
        println!(
            "stress run {i}: {} in {:.1} s, {} steps/s; observer read {read}, flood sent {sent}",
            if ok { "completed" } else { "FAILED" },
            started.elapsed().as_secs_f64(),
            done.summary["steps_per_second"]
        );
        if !ok {
            failures.push(format!("run {i}: {}\n{}", done.status, done.stderr));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {RUNS} runs failed:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
