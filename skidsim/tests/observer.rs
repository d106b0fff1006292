//! An observer that stops reading: a Zenoh peer whose callback on the state key sleeps until the
//! loop, whose puts wait for it (Block), has stopped, then reads on. The run waits for it and goes
//! on: no restart, the in-process digest, and the observer gets every state sample from its first
//! on, each once. This guards Zenoh's runtime (`skidsim/src/placement.rs`, docs/speed.md): with
//! acc and net handed to rx (tx on its own thread) Zenoh dropped the observer after 5 s and it
//! missed samples; with one rx thread
//! the plant's heartbeats stopped with it and the time-master restarted the plant.
//!
//! Needs the service binaries beside `skidsim` (`cargo test --workspace` builds them).

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use skidsim_protocol::keys::Keys;
use skidsim_protocol::seal::unsealed;
use skidsim_protocol::wire::{decode, Data, StateSample, Topic};
use tempfile::TempDir;
use zenoh::Wait;

mod common;

use common::{client_session, finish, in_process_digest, start_joinable_run};

/// The observer stops reading at this sample.
const STALL_AT: usize = 2_000;
/// The recorder's file unchanged this long: the loop has stopped.
const STOPPED_FOR: Duration = Duration::from_millis(500);
/// The longest the observer waits for the loop to stop.
const MAX_STALL: Duration = Duration::from_secs(20);

/// How the observer's stall ended.
#[derive(Debug, PartialEq)]
enum Stall {
    /// The loop stopped while the observer slept, after this long.
    LoopStopped(Duration),
    /// The loop never stopped within [`MAX_STALL`].
    LoopWentOn,
}

/// Sleeps until `csv` has not grown for [`STOPPED_FOR`], or [`MAX_STALL`] has passed.
fn sleep_until_the_loop_stops(csv: &std::path::Path) -> Stall {
    let start = Instant::now();
    let size = || std::fs::metadata(csv).map(|m| m.len()).unwrap_or(0);
    let (mut last, mut since) = (size(), Instant::now());
    while start.elapsed() < MAX_STALL {
        std::thread::sleep(Duration::from_millis(50));
        let now = size();
        if now != last {
            (last, since) = (now, Instant::now());
        } else if since.elapsed() >= STOPPED_FOR {
            return Stall::LoopStopped(start.elapsed());
        }
    }
    Stall::LoopWentOn
}

#[test]
fn a_stalled_observer_is_waited_for_and_then_gets_every_sample() {
    let dir = TempDir::new().unwrap();
    // The paper's 100 s: long enough for the state samples to fill the observer's socket
    // buffers and link queue.
    let path = common::scenario("paper.toml");
    let out = dir.path().join("out");
    let (run, port, run_id) = start_joinable_run(&path, &out, "stalled", &[]);

    let session = client_session(port);
    let keys = Keys::new(&run_id).unwrap();
    let seen = Arc::new(Mutex::new(Vec::<u64>::new()));
    let stall = Arc::new(Mutex::new(None::<Stall>));
    let csv = out.join("samples.csv");
    let (seen_in, stall_in, id) = (seen.clone(), stall.clone(), run_id.clone());
    let subscriber = session
        .declare_subscriber(keys.data(Topic::State))
        .callback(move |sample| {
            let bytes = sample.payload().to_bytes();
            // The plant's samples only (not its hello at the barrier).
            let Ok((header, Data::Sample(_))) =
                unsealed(&bytes).and_then(|m| decode::<Data<StateSample>>(m, &id))
            else {
                return;
            };
            if header.source != "plant" {
                return;
            }
            let count = {
                let mut seen = seen_in.lock().unwrap();
                seen.push(header.step);
                seen.len()
            };
            if count == STALL_AT {
                *stall_in.lock().unwrap() = Some(sleep_until_the_loop_stops(&csv));
            }
        })
        .wait()
        .unwrap();

    let done = finish(run, &out);
    drop(subscriber);
    assert!(
        done.status.success(),
        "the run failed: {}\n{}",
        done.status,
        done.stderr
    );
    let stall = stall.lock().unwrap().take();
    assert!(
        matches!(stall, Some(Stall::LoopStopped(_))),
        "the loop did not wait for the stalled observer: {stall:?}"
    );
    assert_eq!(
        done.summary["network"]["restarts"], 0,
        "a service was restarted: {}",
        done.stderr
    );
    assert_eq!(done.summary["digest"], in_process_digest(&path).as_str());

    let seen = seen.lock().unwrap();
    let steps = done.summary["steps"].as_u64().unwrap();
    let first = *seen.first().expect("the observer heard the plant");
    let expected: Vec<u64> = (first..steps).collect();
    assert!(
        *seen == expected,
        "the observer got {} state samples of steps {first}..{steps} (last {:?}): not each once \
         in order; {stall:?}",
        seen.len(),
        seen.last()
    );
}
