//! A raw Zenoh attacker against unsecured runs on loopback (docs/security.md, "Samples bound to
//! who joined"). It publishes, for the steps just ahead of the run's, on both the state and the
//! control topic: well-formed samples with the right run id, source and epoch under a made-up
//! tag; genuine sealed samples of another run with the same run id and another scenario; and
//! repeats of the run's own samples. Unsealed, the first two would have been taken for the
//! producers' and the genuine ones refused as duplicates. The run must complete with its
//! in-process digest, every refused message counted.
//!
//! Needs the service binaries beside `skidsim` (`cargo test --workspace` builds them).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use skidsim_protocol::keys::Keys;
use skidsim_protocol::seal::{unsealed, TAG_BYTES};
use skidsim_protocol::wire::{decode, decode_header_of_any_run, Progress, Topic};
use tempfile::TempDir;
use zenoh::pubsub::Subscriber;
use zenoh::Wait;

mod common;

use common::{client_session, finish, in_process_digest, rejections, repo, start_joinable_run};

/// The attack is bounded: at most this many messages, for at most this long.
const MAX_MESSAGES: usize = 40_000;
const MAX_ATTACK: Duration = Duration::from_secs(20);
/// How many steps ahead of the plant each round aims at.
const AHEAD: u64 = 8;

/// Genuine sealed frames by topic and step.
type Frames = Arc<Mutex<Vec<(Topic, u64, Vec<u8>)>>>;

fn step_of(frame: &[u8]) -> Option<u64> {
    let (header, _) = decode_header_of_any_run(unsealed(frame).ok()?).ok()?;
    Some(header.step)
}

/// Keeps every state and control frame published on `run_id` while the returned subscribers
/// live.
fn capture(session: &zenoh::Session, run_id: &str, frames: &Frames) -> Vec<Subscriber<()>> {
    let keys = Keys::new(run_id).unwrap();
    [Topic::State, Topic::Control]
        .into_iter()
        .map(|topic| {
            let frames = frames.clone();
            session
                .declare_subscriber(keys.data(topic))
                .callback(move |s| {
                    let frame = s.payload().to_bytes().into_owned();
                    if let Some(step) = step_of(&frame) {
                        frames.lock().unwrap().push((topic, step, frame));
                    }
                })
                .wait()
                .unwrap()
        })
        .collect()
}

/// What the attacker sent.
#[derive(Debug, Default)]
struct Attack {
    replayed_from_other_run: usize,
    forged: usize,
    repeated: usize,
}

/// Attacks the run on `port` until `stop`, aiming at the steps ahead of the plant's progress.
fn attack(
    port: u16,
    run_id: &str,
    other_run: &[(Topic, u64, Vec<u8>)],
    stop: &AtomicBool,
) -> Attack {
    let session = client_session(port);
    let keys = Keys::new(run_id).unwrap();
    let plant_at = Arc::new(AtomicU64::new(0));
    let at = plant_at.clone();
    let run = run_id.to_string();
    let _progress = session
        .declare_subscriber(keys.progress("plant"))
        .callback(move |s| {
            let frame = s.payload().to_bytes();
            if let Ok((_, p)) = unsealed(&frame).and_then(|m| decode::<Progress>(m, &run)) {
                at.fetch_max(p.next_step, Ordering::Relaxed);
            }
        })
        .wait()
        .unwrap();
    let genuine: Frames = Arc::default();
    let _live = capture(&session, run_id, &genuine);
    let mut sent = Attack::default();
    let started = Instant::now();
    let total = |a: &Attack| a.replayed_from_other_run + a.forged + a.repeated;
    while !stop.load(Ordering::Relaxed)
        && started.elapsed() < MAX_ATTACK
        && total(&sent) < MAX_MESSAGES
    {
        let at = plant_at.load(Ordering::Relaxed);
        let ahead = at + 1..=at + AHEAD;
        for (topic, step, frame) in other_run.iter().filter(|(_, k, _)| ahead.contains(k)) {
            session
                .put(keys.data(*topic), frame.clone())
                .wait()
                .unwrap();
            sent.replayed_from_other_run += 1;
            // The same sample under a tag of the attacker's: right run, source, step and epoch.
            let mut forged = unsealed(frame).unwrap().to_vec();
            forged.extend((0..TAG_BYTES).map(|i| (i as u64 ^ step) as u8));
            session.put(keys.data(*topic), forged).wait().unwrap();
            sent.forged += 1;
        }
        let repeats: Vec<(Topic, u64, Vec<u8>)> = std::mem::take(&mut *genuine.lock().unwrap());
        for (topic, _, frame) in repeats.iter().rev().take(16) {
            session
                .put(keys.data(*topic), frame.clone())
                .wait()
                .unwrap();
            sent.repeated += 1;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = session.close().wait();
    sent
}

#[test]
fn forged_replayed_and_repeated_samples_never_change_the_result() {
    let dir = TempDir::new().unwrap();
    // Another run with the same run id (the test's name and process id) and another scenario:
    // its genuine frames have the run's header, and other values.
    let other_out = dir.path().join("other");
    let (other, other_port, other_id) = start_joinable_run(
        &repo().join("scenarios/paper-disturbed.toml"),
        &other_out,
        "forgery",
        &[],
    );
    let captured: Frames = Arc::default();
    let listener = client_session(other_port);
    let subscribers = capture(&listener, &other_id, &captured);
    let done = finish(other, &other_out);
    drop(subscribers);
    let _ = listener.close().wait();
    assert!(
        done.status.success(),
        "the other run failed: {}",
        done.stderr
    );
    let mut other_run = std::mem::take(&mut *captured.lock().unwrap());
    other_run.sort_by_key(|(t, k, _)| (*k, t.name()));
    assert!(
        other_run.len() > 10_000,
        "only {} frames of the other run captured",
        other_run.len()
    );

    let scenario = repo().join("scenarios/paper.toml");
    let expected = in_process_digest(&scenario);
    assert_ne!(
        done.summary["digest"],
        expected.as_str(),
        "the runs must differ"
    );
    let out = dir.path().join("attacked");
    let (run, port, run_id) = start_joinable_run(&scenario, &out, "forgery", &[]);
    assert_eq!(run_id, other_id);
    let stop = Arc::new(AtomicBool::new(false));
    let attacker = {
        let (stop, run_id) = (stop.clone(), run_id.clone());
        std::thread::spawn(move || attack(port, &run_id, &other_run, &stop))
    };
    let attacked = finish(run, &out);
    stop.store(true, Ordering::Relaxed);
    let sent = attacker.join().unwrap();
    let rejected = &attacked.summary["network"]["rejected"];
    println!(
        "forgery: sent {sent:?}; rejected by the participants {rejected} (total {})",
        rejections(&attacked.summary)
    );
    assert!(
        attacked.status.success(),
        "the attacked run failed: {}",
        attacked.stderr
    );
    assert_eq!(
        attacked.summary["digest"],
        expected.as_str(),
        "the attack changed the run"
    );
    assert!(
        sent.forged >= 1000 && sent.replayed_from_other_run >= 1000,
        "the attack sent too little: {sent:?}"
    );
    for who in ["plant", "controller"] {
        assert!(
            rejected[who].as_u64().unwrap_or(0) > 0,
            "{who} rejected nothing: {rejected}"
        );
    }
}
