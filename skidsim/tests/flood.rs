//! A hostile client on loopback floods a distributed run's data keys and its inject key (bounded:
//! at most 20 000 messages and 10 s), with messages that must all be refused: undecodable bytes,
//! an unexpected source, non-finite values, steps from the past or beyond the run, injections
//! that are malformed, out of range, in the past or after the end. The run completes with the
//! in-process digest, the rejections are counted in summary.json, every injection is refused,
//! and the step rate stays within 2x of an undisturbed run of the same scenario measured here.
//!
//! Needs the service binaries beside `skidsim` (`cargo test --workspace` builds them).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde_json::Value;
use skidsim_lockstep::network::NetworkOptions;
use skidsim_model::controller::{Controller, ControllerInput, FrictionEstimate, Gains};
use skidsim_model::core::Core;
use skidsim_model::params::Constants;
use skidsim_model::plant::Environment;
use skidsim_model::state::State;
use skidsim_model::terrain::Friction;
use skidsim_model::trajectory::Reference;
use skidsim_model::{Vec5, Vec7};
use skidsim_protocol::keys::Keys;
use skidsim_protocol::seal::unsealed;
use skidsim_protocol::wire::{
    decode, encode, Data, Header, MasterMessage, PlantRecord, StateSample, Topic, PROTOCOL_VERSION,
};
use tempfile::TempDir;
use zenoh::Wait;

const MAX_MESSAGES: usize = 20_000;
const MAX_FLOOD: Duration = Duration::from_secs(10);

mod common;

use common::{finish, in_process_digest, rejections, repo, start_joinable_run, Finished};

/// What the flood sent and what came back from the inject queryable.
#[derive(Debug, Default)]
struct Flood {
    data: usize,
    injections: usize,
    refused_injections: usize,
    accepted_injections: usize,
    refusal_kinds: std::collections::BTreeMap<String, usize>,
    took: Duration,
}

/// Samples whose values are all in range except one NaN (so refused for their values only).
fn poisoned() -> (
    StateSample,
    Reference,
    skidsim_model::controller::ControllerOutput,
) {
    let state = State {
        q: Vec7::from([0.0; 7]),
        zeta: Vec5::from([0.0; 5]),
    };
    let mut sample = StateSample {
        truth: state,
        measured: state,
        env: Environment {
            friction: Friction::new(0.9, 0.1),
            disturbance: [0.0; 3],
        },
    };
    sample.measured.zeta[1] = f64::NAN;
    let reference = Reference {
        x_d: f64::INFINITY,
        ..Reference::default()
    };
    let mut controller = Controller::new(
        Constants::default(),
        Gains::PAPER,
        0.001,
        FrictionEstimate::Fixed(Friction::new(0.1, 0.9)),
        Friction::new(0.9, 0.1),
        0.0,
    );
    let mut control = controller.step(
        0,
        &ControllerInput {
            measured: state,
            reference: Reference::default(),
        },
    );
    control.eta3r = f64::NAN;
    (sample, reference, control)
}

/// Floods the run until it ends, MAX_MESSAGES are sent or MAX_FLOOD has passed.
fn flood(port: u16, run_id: &str, stop: &AtomicBool) -> Flood {
    let network = NetworkOptions {
        listen: vec!["tcp/127.0.0.1:0".into()],
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        lowlatency: false,
        config_file: None,
        credentials: None,
        ..NetworkOptions::default()
    };
    let session = zenoh::open(network.zenoh_config().unwrap()).wait().unwrap();
    let keys = Keys::new(run_id).unwrap();
    // The grants tell how far the run is, so that "past" injections are surely in the past.
    let grants = session.declare_subscriber(keys.grant()).wait().unwrap();
    let mut granted = 0u64;
    let header = |source: &str, step: u64| Header {
        protocol: PROTOCOL_VERSION,
        run: run_id.to_string(),
        source: source.to_string(),
        step,
        epoch: 0,
    };
    let (state, reference, control) = poisoned();
    let mut f = Flood::default();
    let started = Instant::now();
    let mut i = 0u64;
    // Each round sends 8 data messages and 1 injection.
    while f.data + f.injections + 9 <= MAX_MESSAGES
        && started.elapsed() < MAX_FLOOD
        && !stop.load(Ordering::Relaxed)
    {
        while let Ok(Some(s)) = grants.try_recv() {
            let frame = s.payload().to_bytes();
            if let Ok((_, MasterMessage::Grant { horizon, .. })) =
                unsealed(&frame).and_then(|m| decode::<MasterMessage>(m, run_id))
            {
                granted = granted.max(horizon);
            }
        }
        i += 1;
        let ahead = granted + 1 + i % 64;
        let data: [(Topic, Vec<u8>); 8] = [
            (Topic::State, vec![0xff, 0x13, 0x00, (i % 256) as u8]),
            (
                Topic::State,
                encode(&header("mallory", ahead), &Data::Sample(state)),
            ),
            // The plant's name with a NaN: refused for its values, wherever its step is.
            (
                Topic::State,
                encode(&header("plant", ahead), &Data::Sample(state)),
            ),
            (
                Topic::Reference,
                encode(&header("trajectory", ahead), &Data::Sample(reference)),
            ),
            (
                Topic::Control,
                encode(&header("controller", ahead), &Data::Sample(control)),
            ),
            (
                Topic::ControlRecord,
                encode(&header("controller", ahead), &Data::Batch(vec![control; 4])),
            ),
            // Beyond the run's end.
            (
                Topic::StateRecord,
                encode(
                    &header("plant", 1 << 40),
                    &Data::Sample(PlantRecord {
                        sample: StateSample {
                            measured: state.truth,
                            ..state
                        },
                        applied: [0.0; 4],
                        faults: 0,
                    }),
                ),
            ),
            (Topic::Control, b"{\"not\": \"bincode\"}".to_vec()),
        ];
        for (topic, bytes) in data {
            session.put(keys.data(topic), bytes).wait().unwrap();
            f.data += 1;
        }
        // One injection per round, each of a kind that must be refused.
        let request = match i % 5 {
            0 => "{\"event\": {\"terrain\": {\"a1\": 0.6".to_string(),
            1 => r#"{"event": {"terrain": {"a1": 60.0, "a2": 0.4}}}"#.to_string(),
            2 => r#"{"event": {"disturbance": {"force": [0, 1e9, 0]}}, "at_step": 50000}"#
                .to_string(),
            3 => r#"{"event": {"terrain": {"a1": 0.6, "a2": 0.4}}, "at_step": 1000000000}"#
                .to_string(),
            // In the past: only once a grant is known (before, step 0 would be the future).
            _ if granted > 0 => {
                r#"{"event": {"disturbance": {"force": [0, 0, 90]}}, "at_step": 0}"#.to_string()
            }
            _ => r#"{"event": {"quake": {}}}"#.to_string(),
        };
        let replies = session
            .get(keys.inject())
            .payload(request)
            .timeout(Duration::from_secs(2))
            .wait()
            .unwrap();
        f.injections += 1;
        if let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                let r: Value = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
                if r["accepted"] == true {
                    f.accepted_injections += 1;
                } else {
                    f.refused_injections += 1;
                    *f.refusal_kinds
                        .entry(r["kind"].as_str().unwrap_or("?").to_string())
                        .or_default() += 1;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    f.took = started.elapsed();
    let _ = session.close().wait();
    f
}

fn number(v: &Value, what: &str) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("summary.json has no number {what}: {v}"))
}

#[test]
fn a_flood_of_refused_data_and_injections_changes_nothing_and_is_counted() {
    let dir = TempDir::new().unwrap();
    let scenario = repo().join("scenarios/paper.toml");
    let expected = in_process_digest(&scenario);

    // The undisturbed run, for the digest and the step rate.
    let calm_out = dir.path().join("calm");
    let (calm_run, _, _) = start_joinable_run(&scenario, &calm_out, "calm", &[]);
    let Finished {
        status,
        stderr,
        summary: calm,
        ..
    } = finish(calm_run, &calm_out);
    assert!(status.success(), "undisturbed run failed: {stderr}");
    assert_eq!(calm["digest"], expected.as_str());

    // The same run under the flood.
    let out = dir.path().join("flooded");
    let (run, port, run_id) = start_joinable_run(&scenario, &out, "flood", &[]);
    let stop = Arc::new(AtomicBool::new(false));
    let flooder = {
        let (stop, run_id) = (stop.clone(), run_id.clone());
        std::thread::spawn(move || flood(port, &run_id, &stop))
    };
    let Finished {
        status,
        stderr,
        summary,
        ..
    } = finish(run, &out);
    stop.store(true, Ordering::Relaxed);
    let f = flooder.join().unwrap();
    assert!(status.success(), "the flooded run failed: {stderr}");

    let rejected = &summary["network"]["rejected"];
    let total = rejections(&summary);
    let (calm_rate, flood_rate) = (
        number(&calm["steps_per_second"], "steps_per_second"),
        number(&summary["steps_per_second"], "steps_per_second"),
    );
    println!(
        "flood: {} data messages and {} injections in {:?}; refused injections {:?}; \
         rejected by the participants {rejected} (total {total}); \
         {calm_rate:.0} steps/s undisturbed, {flood_rate:.0} steps/s flooded (ratio {:.2})",
        f.data,
        f.injections,
        f.took,
        f.refusal_kinds,
        calm_rate / flood_rate
    );

    assert_eq!(
        summary["digest"],
        expected.as_str(),
        "the flood changed the run"
    );
    assert_eq!(summary["steps"], 100_000);
    assert!(f.data + f.injections <= MAX_MESSAGES);
    assert!(
        f.data >= 1000,
        "the flood sent only {} data messages",
        f.data
    );
    assert_eq!(f.accepted_injections, 0, "an injection was accepted");
    assert!(
        f.refused_injections * 10 >= f.injections * 9,
        "only {} of {} injections answered",
        f.refused_injections,
        f.injections
    );
    for kind in ["malformed", "invalid", "after_end"] {
        assert!(f.refusal_kinds.contains_key(kind), "no {kind} refusal");
    }
    // Every data message goes to at least one participant that refuses it; some are lost
    // before routes exist or after a participant finished.
    assert!(
        total as usize * 2 >= f.data,
        "{total} rejections counted for {} hostile data messages",
        f.data
    );
    for who in ["plant", "controller", "recorder"] {
        assert!(
            rejected[who].as_u64().unwrap_or(0) > 0,
            "{who} rejected nothing: {rejected}"
        );
    }
    assert!(
        flood_rate * 2.0 >= calm_rate,
        "the flood slowed the run more than 2x: {flood_rate:.0} against {calm_rate:.0} steps/s"
    );
}
