//! Golden messages of the wire format: each message's bytes, its Rust type and its value as
//! serde JSON, in `tests/golden/messages.json`, so that an implementation in another language,
//! or the Python client through its binding, is tested against exactly what the services send.
//! Between them the messages hold every variant of every enum of the wire (so that a reordered
//! enum changes their bytes): the data variants, every master message, join reply, event, fault
//! kind and fault slot, every link, side, measurement, noise channel and role. Beside them,
//! `tests/golden/constants.json`: the protocol's constants, the wire order and names of the
//! enums that no message carries (the topics) and of those it does, and a run's keys.
//! `SKIDSIM_WRITE_GOLDEN=1` rewrites both files after a deliberate change of the format (and of
//! PROTOCOL_VERSION).

use serde::Serialize;
use serde_json::{json, Value};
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
use skidsim_protocol::keys::{Keys, MASTER_NAME};
use skidsim_protocol::seal::{SealKey, KEY_BYTES, TAG_BYTES};
use skidsim_protocol::wire::{
    encode, Admission, Data, Header, JoinReply, JoinRequest, Lost, MasterMessage, PlantRecord,
    Progress, ReadyReply, Report, RestorePoint, Role, RunConfig, SenderKey, Snapshot, StateSample,
    Topic, BATCH, MAX_MESSAGE_BYTES, PROTOCOL_VERSION,
};

/// A golden message: its name, the name of its Rust type (as the Python binding's codecs are
/// named), its header's step and its body.
fn entry<B: Serialize>(name: &str, type_name: &str, step: u64, body: &B) -> Value {
    let header = Header {
        protocol: PROTOCOL_VERSION,
        run: "golden-run".into(),
        source: "plant".into(),
        step,
        epoch: if name.contains("epoch") { 3 } else { 0 },
    };
    json!({
        "name": name,
        "type": type_name,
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
        conflict: Some("two different samples of step 7 on state".into()),
    };
    let done = Progress {
        next_step: 100_000,
        request: None,
        finished: true,
        rejected: 0,
        digest: Some("ab".repeat(32)),
        conflict: None,
    };
    // Every target of every fault kind, every fault slot and every noise channel: what a grant
    // carries after such injections.
    let mut targets: Vec<Event> = Vec::new();
    for link in [Link::State, Link::Control] {
        targets.push(Event::Fault(Fault::LinkDelay { link, steps: 3 }));
        targets.push(Event::Fault(Fault::LinkLoss {
            link,
            probability: 0.5,
            seed: 1,
        }));
        targets.push(Event::ClearFault(FaultSlot::LinkDelay(link)));
        targets.push(Event::ClearFault(FaultSlot::LinkLoss(link)));
    }
    for measurement in Measurement::ALL {
        targets.push(Event::Fault(Fault::SensorStuck { measurement }));
        targets.push(Event::ClearFault(FaultSlot::SensorStuck(measurement)));
    }
    targets.push(Event::Fault(Fault::SensorBias {
        measurement: Measurement::Dq1,
        bias: 0.125,
    }));
    targets.push(Event::ClearFault(FaultSlot::SensorBias(Measurement::Dq1)));
    targets.push(Event::ClearFault(FaultSlot::SensorNoise(Measurement::Eta3)));
    for side in [Side::Right, Side::Left] {
        targets.push(Event::Fault(Fault::DriveLoss { side }));
        targets.push(Event::ClearFault(FaultSlot::DriveLoss(side)));
    }
    targets.push(Event::Fault(Fault::JointLimit {
        joint: 1,
        limit: 10.0,
    }));
    targets.push(Event::ClearFault(FaultSlot::JointLimit(2)));
    for channel in [NoiseChannel::Eta1, NoiseChannel::Eta2, NoiseChannel::Eta3r] {
        targets.push(Event::Noise {
            channel,
            spec: NoiseSpec {
                sigma: 0.0,
                seed: u64::MAX,
            },
        });
    }
    let every_target: Vec<ScheduledEvent> = targets
        .into_iter()
        .enumerate()
        .map(|(i, event)| ScheduledEvent {
            step: 60_000 + i as u64,
            event,
        })
        .collect();
    json!([
        entry(
            "state sample",
            "Data<StateSample>",
            7,
            &Data::Sample(sample)
        ),
        entry("hello", "Data<StateSample>", 0, &Data::<StateSample>::Hello),
        entry(
            "reference sample",
            "Data<Reference>",
            30_000,
            &Data::Sample(reference)
        ),
        entry(
            "control sample",
            "Data<ControllerOutput>",
            7,
            &Data::Sample(control)
        ),
        entry(
            "join request",
            "JoinRequest",
            0,
            &JoinRequest {
                role: Role::Federate,
                blocking: true,
                instance: 0x0123_4567_89ab_cdef,
            }
        ),
        entry(
            "join accepted",
            "JoinReply",
            0,
            &JoinReply::Accepted(Box::new(Admission {
                config: RunConfig {
                    scenario_toml: "name = \"x\"\n".into(),
                    events: events.clone(),
                    steps: 100_000,
                    window: 4096,
                    force_from: Some("pyfed".into()),
                    checkpoint_every: 10_000,
                },
                key: KEY,
                master_key: [0xa5; KEY_BYTES],
            }))
        ),
        entry(
            "join refused",
            "JoinReply",
            0,
            &JoinReply::Refused("protocol version 2 is not 1".into())
        ),
        entry("barrier", "MasterMessage", 0, &MasterMessage::Barrier),
        entry(
            "grant",
            "MasterMessage",
            4096,
            &MasterMessage::Grant {
                horizon: 4096,
                first_event: 3,
                events: events.clone()
            }
        ),
        entry(
            "finished",
            "MasterMessage",
            100_000,
            &MasterMessage::Finished(vec![Report {
                name: "recorder".into(),
                role: Role::Recorder,
                progress: done.clone()
            }])
        ),
        entry(
            "abort",
            "MasterMessage",
            0,
            &MasterMessage::Abort("`plant` vanished at step 41233".into())
        ),
        entry(
            "force sample",
            "Data<[f64; 3]>",
            12,
            &Data::Sample([0.5f64, -1.0, 25.0])
        ),
        entry(
            "reference batch",
            "Data<Reference>",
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
            "Data<PlantRecord>",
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
            "MasterMessage",
            60_000,
            &MasterMessage::Grant {
                horizon: 60_000,
                first_event: 5,
                events: faults
            }
        ),
        entry("progress", "Progress", 70_000, &progress),
        entry(
            "snapshot in epoch 3",
            "Snapshot",
            20_000,
            &Snapshot {
                state: vec![0, 1, 254, 255],
            }
        ),
        entry(
            "recovering",
            "MasterMessage",
            0,
            &MasterMessage::Recovering(vec![Lost {
                name: "plant".into(),
                instance: u64::MAX,
                why: "vanished at step 20417".into(),
            }])
        ),
        entry(
            "restore in epoch 3",
            "MasterMessage",
            20_000,
            &MasterMessage::Restore(Box::new(RestorePoint {
                epoch: 3,
                step: 20_000,
                events: events.clone(),
                snapshots: vec![("pyfed".into(), vec![7, 0, 200])],
                instances: vec![("pyfed".into(), 300)],
            }))
        ),
        entry("final progress", "Progress", 100_000, &done),
        entry(
            "grant with every fault target",
            "MasterMessage",
            70_000,
            &MasterMessage::Grant {
                horizon: 70_000,
                first_event: 16,
                events: every_target,
            }
        ),
        entry(
            "finished with every role",
            "MasterMessage",
            100_000,
            &MasterMessage::Finished(
                [
                    Role::Plant,
                    Role::Controller,
                    Role::Trajectory,
                    Role::Recorder,
                    Role::Federate
                ]
                .into_iter()
                .map(|role| Report {
                    name: role.name().into(),
                    role,
                    progress: done.clone(),
                })
                .collect()
            )
        ),
        entry(
            "join request of a plant",
            "JoinRequest",
            0,
            &JoinRequest {
                role: Role::Plant,
                blocking: false,
                instance: 251,
            }
        ),
        entry("ready request", "()", 0, &()),
        entry(
            "ready accepted",
            "ReadyReply",
            0,
            &ReadyReply::Ready(vec![SenderKey {
                name: "plant".into(),
                instance: 251,
                key: KEY,
            }])
        ),
        entry(
            "ready not yet",
            "ReadyReply",
            0,
            &ReadyReply::NotYet("waiting for `pyfed` to join".into())
        ),
        entry(
            "ready refused",
            "ReadyReply",
            0,
            &ReadyReply::Refused("not a participant of this run".into())
        ),
    ])
}

/// The variants of a unit-only enum in wire order, with their JSON names: index `i` decoded.
fn variants<T: serde::de::DeserializeOwned + Serialize + std::fmt::Debug>() -> Value {
    (0u32..)
        .map_while(|i| {
            let bytes = skidsim_protocol::wire::encode_body(&i);
            skidsim_protocol::wire::decode_value::<T>(&bytes).ok()
        })
        .map(|v| json!([format!("{v:?}"), serde_json::to_value(&v).unwrap()]))
        .collect()
}

/// The key of the golden admission and of the sealed example.
const KEY: [u8; KEY_BYTES] = {
    let mut key = [0u8; KEY_BYTES];
    let mut i = 0;
    while i < KEY_BYTES {
        key[i] = i as u8;
        i += 1;
    }
    key
};

fn constants() -> Value {
    let keys = Keys::new("golden-run").unwrap();
    let message = b"a message".to_vec();
    let sealed = SealKey::new(&KEY).seal(message.clone());
    json!({
        "KEY_BYTES": KEY_BYTES,
        "TAG_BYTES": TAG_BYTES,
        "sealed": {
            "key": hex::encode(KEY),
            "message": hex::encode(&message),
            "frame": hex::encode(&sealed),
        },
        "PROTOCOL_VERSION": PROTOCOL_VERSION,
        "MAX_MESSAGE_BYTES": MAX_MESSAGE_BYTES,
        "MASTER_NAME": MASTER_NAME,
        "BATCH": BATCH,
        "topics": Topic::ALL.iter().map(|t| json!([format!("{t:?}"), t.name()])).collect::<Vec<_>>(),
        "topic_variants": variants::<Topic>(),
        "roles": variants::<Role>(),
        "links": variants::<Link>(),
        "sides": variants::<Side>(),
        "measurements": variants::<Measurement>(),
        "noise_channels": variants::<NoiseChannel>(),
        "keys": {
            "data/record/state": keys.data(Topic::StateRecord),
            "join": keys.join(),
            "ready": keys.ready(),
            "grant": keys.grant(),
            "progress/pyfed": keys.progress("pyfed"),
            "inject": keys.inject(),
            "status": keys.status(),
            "checkpoint/pyfed": keys.checkpoint("pyfed"),
            "alive/pyfed/300": keys.alive("pyfed", 300),
            "alive_all": keys.alive_all(),
        },
    })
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
        assert_eq!(mine["type"], given["type"], "message {}", given["name"]);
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

#[test]
fn constants_and_enum_orders_match_the_golden_file() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/constants.json");
    let now = constants();
    if std::env::var_os("SKIDSIM_WRITE_GOLDEN").is_some() {
        std::fs::write(&path, serde_json::to_string_pretty(&now).unwrap() + "\n").unwrap();
    }
    let stored: Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("golden file exists")).unwrap();
    assert_eq!(
        now, stored,
        "a constant, an enum's order or a key moved (bump PROTOCOL_VERSION)"
    );
}

#[test]
fn the_golden_messages_hold_every_variant_of_the_wire_enums() {
    let text = serde_json::to_string(&messages()).unwrap();
    let all = |names: Value| {
        names
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v[1].as_str().unwrap().to_string())
            .collect::<Vec<_>>()
    };
    let c = constants();
    for key in ["roles", "links", "sides", "measurements", "noise_channels"] {
        for name in all(c[key].clone()) {
            assert!(text.contains(&format!("\"{name}\"")), "no {key} {name}");
        }
    }
    for variant in [
        "Hello",
        "Sample",
        "Batch",
        "Barrier",
        "Grant",
        "Finished",
        "Abort",
        "Recovering",
        "Restore",
        "Accepted",
        "Refused",
        "Terrain",
        "Disturbance",
        "Noise",
        "Fault",
        "ClearFault",
        "LinkDelay",
        "LinkLoss",
        "SensorStuck",
        "SensorBias",
        "SensorNoise",
        "Saturation",
        "DriveLoss",
        "JointLimit",
        "Ready",
        "NotYet",
    ] {
        assert!(
            text.contains(&format!("\"{variant}\"")),
            "no variant {variant}"
        );
    }
}
