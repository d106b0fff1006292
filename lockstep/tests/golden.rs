//! Golden messages of the wire format: each message's bytes and its value as serde JSON, in
//! `tests/golden/messages.json`, so that an implementation in another language (the Python
//! client) is tested against exactly what the services send. `SKIDSIM_WRITE_GOLDEN=1`
//! rewrites the file after a deliberate change of the format (and of PROTOCOL_VERSION).

use serde::Serialize;
use serde_json::{json, Value};
use skidsim_lockstep::wire::{
    encode, Data, Header, JoinReply, JoinRequest, Lost, MasterMessage, PlantRecord, Progress,
    Report, RestorePoint, Role, RunConfig, Snapshot, StateSample, PROTOCOL_VERSION,
};
use skidsim_model::controller::{Controller, ControllerInput, FrictionEstimate, Gains};
use skidsim_model::core::Core;
use skidsim_model::events::{Event, ScheduledEvent};
use skidsim_model::faults::{Fault, FaultSlot, Link, Measurement, Side};
use skidsim_model::noise::{NoiseChannel, NoiseSpec};
use skidsim_model::params::Constants;
use skidsim_model::plant::Environment;
use skidsim_model::state::State;
use skidsim_model::terrain::Friction;
use skidsim_model::trajectory::Reference;
use skidsim_model::{Vec5, Vec7};

fn entry<B: Serialize>(name: &str, step: u64, body: &B) -> Value {
    let header = Header {
        protocol: PROTOCOL_VERSION,
        run: "golden-run".into(),
        source: "plant".into(),
        step,
        epoch: if name.contains("epoch") { 3 } else { 0 },
    };
    json!({
        "name": name,
        "hex": hex::encode(encode(&header, body)),
        "header": serde_json::to_value(&header).unwrap(),
        "body": serde_json::to_value(body).unwrap(),
    })
}

fn messages() -> Value {
    let state = State {
        q: Vec7::from([-10.0, -10.5, 0.25, 1.5, -2.5, 1.8, 0.8]),
        zeta: Vec5::new(0.5, -0.25, 0.125, 1e-300, -3.5),
    };
    let env = Environment {
        friction: Friction::new(0.9, 0.1),
        disturbance: [0.0, -1.5, 2.0e5],
    };
    let mut measured = state;
    measured.zeta[0] = 0.51;
    measured.q[2] = -0.75;
    let sample = StateSample {
        truth: state,
        measured,
        env,
    };
    let reference = Reference {
        segment: 2,
        x_d: 20.0,
        y_d: -10.0,
        xdot_d: 1.0,
        ydot_d: -0.0,
        theta_d: -0.1,
        v_d: 1.0,
        omega_d: -0.1,
        q_rd: [2.0, 1.0],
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
    let control = controller.step(
        7,
        &ControllerInput {
            measured: state,
            reference,
        },
    );
    let events = vec![
        ScheduledEvent {
            step: 40_000,
            event: Event::Terrain(Friction::new(0.6, 0.4)),
        },
        ScheduledEvent {
            step: 0,
            event: Event::Noise {
                channel: NoiseChannel::Eta3r,
                spec: NoiseSpec {
                    sigma: 0.1,
                    seed: 63,
                },
            },
        },
        ScheduledEvent {
            step: 300,
            event: Event::Disturbance([1.0, 2.0, 3.0]),
        },
    ];
    // Every fault kind and a clear: what a grant carries after fault injections.
    let faults: Vec<ScheduledEvent> = [
        Event::Fault(Fault::LinkDelay {
            link: Link::Control,
            steps: 20,
        }),
        Event::Fault(Fault::LinkLoss {
            link: Link::State,
            probability: 0.05,
            seed: 7,
        }),
        Event::Fault(Fault::SensorStuck {
            measurement: Measurement::Theta,
        }),
        Event::Fault(Fault::SensorBias {
            measurement: Measurement::Eta1,
            bias: -0.25,
        }),
        Event::Fault(Fault::SensorNoise {
            measurement: Measurement::Dq2,
            sigma: 0.5,
            seed: 300,
        }),
        Event::Fault(Fault::Saturation { limit: 40.0 }),
        Event::Fault(Fault::DriveLoss { side: Side::Left }),
        Event::Fault(Fault::JointLimit {
            joint: 2,
            limit: 150.0,
        }),
        Event::ClearFault(FaultSlot::LinkLoss(Link::State)),
        Event::ClearFault(FaultSlot::Saturation),
        Event::ClearFault(FaultSlot::JointLimit(1)),
    ]
    .into_iter()
    .enumerate()
    .map(|(i, event)| ScheduledEvent {
        step: 50_000 + 100 * i as u64,
        event,
    })
    .collect();
    let progress = Progress {
        next_step: 70_000,
        request: Some(70_001),
        finished: false,
        rejected: 3,
        digest: None,
    };
    let done = Progress {
        next_step: 100_000,
        request: None,
        finished: true,
        rejected: 0,
        digest: Some("ab".repeat(32)),
    };
    json!([
        entry("state sample", 7, &Data::Sample(sample)),
        entry("hello", 0, &Data::<StateSample>::Hello),
        entry("reference sample", 30_000, &Data::Sample(reference)),
        entry("control sample", 7, &Data::Sample(control)),
        entry(
            "join request",
            0,
            &JoinRequest {
                role: Role::Federate,
                blocking: true,
                instance: 0x0123_4567_89ab_cdef,
            }
        ),
        entry(
            "join accepted",
            0,
            &JoinReply::Accepted(RunConfig {
                scenario_toml: "name = \"x\"\n".into(),
                events: events.clone(),
                steps: 100_000,
                window: 4096,
                force_from: Some("pyfed".into()),
                checkpoint_every: 10_000,
            })
        ),
        entry(
            "join refused",
            0,
            &JoinReply::Refused("protocol version 2 is not 1".into())
        ),
        entry("barrier", 0, &MasterMessage::Barrier),
        entry(
            "grant",
            4096,
            &MasterMessage::Grant {
                horizon: 4096,
                first_event: 3,
                events: events.clone()
            }
        ),
        entry(
            "finished",
            100_000,
            &MasterMessage::Finished(vec![Report {
                name: "recorder".into(),
                role: Role::Recorder,
                progress: done.clone()
            }])
        ),
        entry(
            "abort",
            0,
            &MasterMessage::Abort("`plant` vanished at step 41233".into())
        ),
        entry("force sample", 12, &Data::Sample([0.5f64, -1.0, 25.0])),
        entry(
            "reference batch",
            64,
            &Data::Batch(vec![
                reference,
                Reference {
                    segment: 3,
                    ..reference
                }
            ])
        ),
        entry(
            "plant record",
            7,
            &Data::Batch(vec![
                PlantRecord {
                    sample,
                    applied: [12.5, 0.0, -40.0, 150.0],
                    faults: 0,
                },
                PlantRecord {
                    sample,
                    applied: [1.0, -2.0, 3.0, -4.0],
                    faults: (1 << 13) | (1 << 9),
                }
            ])
        ),
        entry(
            "grant with faults",
            60_000,
            &MasterMessage::Grant {
                horizon: 60_000,
                first_event: 5,
                events: faults
            }
        ),
        entry("progress", 70_000, &progress),
        entry(
            "snapshot in epoch 3",
            20_000,
            &Snapshot {
                state: vec![0, 1, 254, 255],
            }
        ),
        entry(
            "recovering",
            0,
            &MasterMessage::Recovering(vec![Lost {
                name: "plant".into(),
                instance: u64::MAX,
                why: "vanished at step 20417".into(),
            }])
        ),
        entry(
            "restore in epoch 3",
            20_000,
            &MasterMessage::Restore(Box::new(RestorePoint {
                epoch: 3,
                step: 20_000,
                events: events.clone(),
                snapshots: vec![("pyfed".into(), vec![7, 0, 200])],
                instances: vec![("pyfed".into(), 300)],
            }))
        ),
        entry("final progress", 100_000, &done),
    ])
}

#[test]
fn wire_format_matches_the_golden_messages() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/messages.json");
    let now = messages();
    if std::env::var_os("SKIDSIM_WRITE_GOLDEN").is_some() {
        std::fs::write(&path, serde_json::to_string_pretty(&now).unwrap() + "\n").unwrap();
    }
    let stored: Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("golden file exists")).unwrap();
    // The bytes are the contract; the JSON beside them describes the value for other languages
    // (compared as text would need float round-trip parsing, which is not what is tested here).
    for (mine, given) in now
        .as_array()
        .unwrap()
        .iter()
        .zip(stored.as_array().unwrap())
    {
        assert_eq!(mine["name"], given["name"]);
        assert_eq!(
            mine["hex"], given["hex"],
            "message {} changed: the wire format moved (bump PROTOCOL_VERSION)",
            given["name"]
        );
    }
    assert_eq!(
        now.as_array().unwrap().len(),
        stored.as_array().unwrap().len()
    );
}
