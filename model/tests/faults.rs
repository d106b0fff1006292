//! The simulated faults (model/src/faults.rs): each does what it says, losses are reproducible
//! from their seed and independent of where a run is restored, and a run restored in the middle
//! of its faults equals the uninterrupted one.

use skidsim_model::core::Core;
use skidsim_model::events::{Event, ScheduledEvent};
use skidsim_model::faults::{
    flags, is_lost, ActuatorFaults, Fault, FaultSlot, Link, LinkFaults, Measurement, SensorFaults,
    Side,
};
use skidsim_model::runner::InProcessRun;
use skidsim_model::sample::RunDigest;
use skidsim_model::sensor::Sensor;
use skidsim_model::state::State;
use skidsim_model::Vec5;

const FAULTS: &str = include_str!("../../scenarios/paper-faults.toml");
const PAPER: &str = include_str!("../../scenarios/paper.toml");

fn set<T: Copy>(link: &mut LinkFaults<T>, fault: Fault) {
    link.apply(fault.slot(), Some(&fault));
}

#[test]
fn a_delay_shifts_by_exactly_d_steps_and_holds_while_the_line_fills() {
    let mut link = LinkFaults::new(Link::Control);
    let sent = |k: u64| k as f64 * 10.0;
    let mut got = Vec::new();
    for k in 0..100 {
        if k == 20 {
            set(
                &mut link,
                Fault::LinkDelay {
                    link: Link::Control,
                    steps: 7,
                },
            );
        }
        if k == 60 {
            link.apply(FaultSlot::LinkDelay(Link::Control), None);
        }
        got.push(link.pass(k, sent(k)));
    }
    for k in 0..100u64 {
        let expected = match k {
            0..20 | 60.. => sent(k),
            // The last value received before the delay, until the line has filled.
            20..27 => sent(19),
            _ => sent(k - 7),
        };
        assert_eq!(got[k as usize], expected, "step {k}");
    }
    assert_eq!(link.flags(), 0);
}

#[test]
fn a_delay_on_the_other_link_does_nothing() {
    let mut link = LinkFaults::new(Link::State);
    set(
        &mut link,
        Fault::LinkDelay {
            link: Link::Control,
            steps: 3,
        },
    );
    assert_eq!(link.pass(5, 1.5), 1.5);
    assert_eq!(link.flags(), 0);
}

#[test]
fn losses_have_the_rate_of_their_probability_and_depend_on_the_seed_alone() {
    let n = 200_000u64;
    for (p, seed) in [(0.05, 7), (0.5, 8), (0.9, 9)] {
        let lost: Vec<bool> = (0..n).map(|k| is_lost(seed, Link::State, k, p)).collect();
        let rate = lost.iter().filter(|&&l| l).count() as f64 / n as f64;
        // 5 standard deviations of a binomial rate.
        let tolerance = 5.0 * (p * (1.0 - p) / n as f64).sqrt();
        assert!((rate - p).abs() < tolerance, "p = {p}: rate {rate}");
        // Counter-based: the draw of step k does not depend on the draws before it.
        for k in [0, 1, 12_345, n - 1] {
            assert_eq!(is_lost(seed, Link::State, k, p), lost[k as usize]);
        }
        let other_seed: Vec<bool> = (0..n)
            .map(|k| is_lost(seed + 1, Link::State, k, p))
            .collect();
        let other_link: Vec<bool> = (0..n).map(|k| is_lost(seed, Link::Control, k, p)).collect();
        assert_ne!(lost, other_seed);
        assert_ne!(lost, other_link);
    }
    assert!((0..1000).all(|k| !is_lost(1, Link::State, k, 0.0)));
    assert!((0..1000).all(|k| is_lost(1, Link::State, k, 1.0)));
}

#[test]
fn a_lost_message_is_replaced_by_the_last_value_received() {
    let loss = Fault::LinkLoss {
        link: Link::State,
        probability: 0.3,
        seed: 42,
    };
    let mut link = LinkFaults::new(Link::State);
    set(&mut link, loss);
    let mut last = None;
    let mut lost = 0;
    for k in 0..10_000u64 {
        let sent = k as f64;
        let got = link.pass(k, sent);
        if is_lost(42, Link::State, k, 0.3) {
            lost += 1;
            assert_eq!(got, last.unwrap_or(sent), "step {k}");
            assert_ne!(link.flags() & flags::STATE_LOST, 0);
        } else {
            assert_eq!(got, sent, "step {k}");
            assert_eq!(link.flags(), flags::STATE_LOSS);
        }
        last = Some(got);
    }
    assert!((2_700..3_300).contains(&lost), "{lost} lost");
}

fn state(values: [f64; 12]) -> State {
    State::from_array(values)
}

#[test]
fn a_stuck_measurement_keeps_its_last_value_and_a_bias_adds() {
    let mut sensor = SensorFaults::default();
    let truth = |k: u64| state(std::array::from_fn(|i| (k * 100 + i as u64) as f64));
    assert_eq!(sensor.measure(&truth(0)), truth(0));
    let stuck = Fault::SensorStuck {
        measurement: Measurement::Theta,
    };
    let bias = Fault::SensorBias {
        measurement: Measurement::Eta2,
        bias: -0.5,
    };
    sensor.apply(stuck.slot(), Some(&stuck));
    sensor.apply(bias.slot(), Some(&bias));
    assert_eq!(sensor.flags(), flags::SENSOR_STUCK | flags::SENSOR_BIAS);
    for k in 1..50 {
        let m = sensor.measure(&truth(k)).to_array();
        let t = truth(k).to_array();
        for i in 0..12 {
            let expected = match i {
                2 => truth(0).to_array()[2],
                8 => t[8] - 0.5,
                _ => t[i],
            };
            assert_eq!(m[i], expected, "step {k}, measurement {i}");
        }
    }
    sensor.apply(FaultSlot::SensorStuck(Measurement::Theta), None);
    sensor.apply(FaultSlot::SensorBias(Measurement::Eta2), None);
    assert_eq!(sensor.measure(&truth(50)), truth(50));
    assert_eq!(sensor.flags(), 0);
}

#[test]
fn extra_sensor_noise_has_its_sigma_and_acts_on_its_measurement_alone() {
    let mut sensor = Sensor::default();
    sensor.apply(&Event::Fault(Fault::SensorNoise {
        measurement: Measurement::X,
        sigma: 0.2,
        seed: 5,
    }));
    let truth = state([1.0; 12]);
    let xs: Vec<f64> = (0..20_000)
        .map(|k| {
            let m = sensor.step(k, &truth).to_array();
            assert_eq!(&m[1..], &truth.to_array()[1..]);
            m[0] - 1.0
        })
        .collect();
    let mean = xs.iter().sum::<f64>() / xs.len() as f64;
    let std = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
    assert!(
        mean.abs() < 0.01 && (std - 0.2).abs() < 0.01,
        "{mean} {std}"
    );
    assert_eq!(sensor.faults(), flags::SENSOR_NOISE);
}

#[test]
fn actuator_faults_clamp_and_zero_what_they_act_on() {
    let mut a = ActuatorFaults::default();
    let u = Vec5::new(300.0, -250.0, 7.0, -80.0, 120.0);
    // Without a fault the input is applied, the virtual force excepted (no actuator).
    assert_eq!(a.actuate(&u), Vec5::new(300.0, -250.0, 0.0, -80.0, 120.0));
    let on = |a: &mut ActuatorFaults, f: Fault| a.apply(f.slot(), Some(&f));
    on(&mut a, Fault::Saturation { limit: 100.0 });
    assert_eq!(a.actuate(&u), Vec5::new(100.0, -100.0, 0.0, -80.0, 100.0));
    on(&mut a, Fault::DriveLoss { side: Side::Left });
    assert_eq!(a.actuate(&u), Vec5::new(100.0, 0.0, 0.0, -80.0, 100.0));
    on(
        &mut a,
        Fault::JointLimit {
            joint: 1,
            limit: 50.0,
        },
    );
    assert_eq!(a.actuate(&u), Vec5::new(100.0, 0.0, 0.0, -50.0, 100.0));
    assert_eq!(
        a.flags(),
        flags::SATURATION | flags::DRIVE_LOSS_LEFT | flags::JOINT1_LIMIT
    );
    a.apply(FaultSlot::Saturation, None);
    a.apply(FaultSlot::DriveLoss(Side::Left), None);
    on(&mut a, Fault::DriveLoss { side: Side::Right });
    on(
        &mut a,
        Fault::JointLimit {
            joint: 2,
            limit: 10.0,
        },
    );
    assert_eq!(a.actuate(&u), Vec5::new(0.0, -250.0, 0.0, -50.0, 10.0));
    // A NaN stays NaN, so that a diverging controller is still detected.
    assert!(a.actuate(&Vec5::repeat(f64::NAN))[4].is_nan());
}

/// The digest of a run of `text` over its first `steps` steps.
fn digest(text: &str, steps: u64) -> String {
    let mut scenario = skidsim_scenario::parse(text).unwrap();
    scenario.steps = steps;
    let mut run = InProcessRun::new(&scenario);
    let mut digest = RunDigest::new();
    run.run_to_end(|s| digest.add(s)).unwrap();
    digest.hex()
}

#[test]
fn the_fault_scenario_is_reproducible_and_differs_from_the_paper_run() {
    let steps = 100_000;
    let faulted = digest(FAULTS, steps);
    assert_eq!(faulted, digest(FAULTS, steps));
    assert_ne!(faulted, digest(PAPER, steps));
    // Each fault alone, for 2 s, changes the run, and is flagged in exactly its samples.
    let scenario = skidsim_scenario::parse(FAULTS).unwrap();
    let mut paper = skidsim_scenario::parse(PAPER).unwrap();
    let mut seen = std::collections::HashSet::new();
    for e in &scenario.events {
        let Event::Fault(fault) = e.event else {
            continue;
        };
        paper.steps = e.step + 3_000;
        let events = paper.events.iter().copied().chain([*e, clear_after(*e)]);
        let mut run = InProcessRun::with_events(&paper, events.collect());
        let mut d = RunDigest::new();
        let mut flagged = 0;
        run.run_to_end(|s| {
            d.add(s);
            flagged += (s.faults != 0) as u64;
        })
        .unwrap();
        let mut unfaulted = InProcessRun::new(&paper);
        let mut u = RunDigest::new();
        unfaulted.run_to_end(|s| u.add(s)).unwrap();
        assert_ne!(d.hex(), u.hex(), "{fault:?} changed nothing");
        assert_eq!(flagged, 2_000, "{fault:?}");
        assert!(seen.insert(fault.kind().to_string() + &d.hex()));
    }
    assert_eq!(seen.len(), 10);
}

/// The clear of a fault event 2 s after it.
fn clear_after(e: ScheduledEvent) -> ScheduledEvent {
    let Event::Fault(fault) = e.event else {
        unreachable!("a fault event")
    };
    ScheduledEvent {
        step: e.step + 2_000,
        event: Event::ClearFault(fault.slot()),
    }
}

#[test]
fn a_run_restored_in_the_middle_of_its_faults_equals_the_uninterrupted_one() {
    let mut scenario = skidsim_scenario::parse(FAULTS).unwrap();
    scenario.steps = 60_000;
    let mut whole = InProcessRun::new(&scenario);
    let bits = |s: &skidsim_model::sample::Sample| s.values().map(f64::to_bits);
    let mut reference = Vec::new();
    whole.run_to_end(|s| reference.push(bits(s))).unwrap();
    // During the control delay, the control loss, the state delay and the state loss.
    for at in [6_500, 12_000, 38_500, 55_000] {
        let mut first = InProcessRun::new(&scenario);
        for _ in 0..at {
            first.step().unwrap().unwrap();
        }
        // Through the serialised form, as a checkpoint travels.
        let snapshot = serde_json::to_string(&first.snapshot()).unwrap();
        let restored_snapshot = serde_json::from_str(&snapshot).unwrap();
        assert_eq!(first.snapshot(), restored_snapshot);
        let mut resumed = InProcessRun::new(&scenario);
        resumed.restore(&restored_snapshot);
        let mut k = at as usize;
        resumed
            .run_to_end(|s| {
                assert_eq!(bits(s), reference[k], "restored at {at}, step {k}");
                k += 1;
            })
            .unwrap();
        assert_eq!(k, reference.len());
    }
}
