//! Simulated faults in the robot's world (docs/faults.md): a link that
//! delays or loses its messages, a sensor that sticks, drifts or gets noisier, actuators that
//! saturate, lose a side's drive or a joint's torque.
//!
//! Faults are events ([`crate::events::Event::Fault`], ended by
//! [`crate::events::Event::ClearFault`]), and all their logic lives here, in types the pure cores
//! own: the state link (plant → controller) in the controller, which applies it to the state it
//! reads; the control link (controller → plant) and the actuators in the plant, which apply them
//! to the u it is given; the sensor faults in the sensor. So the in-process runner and the
//! services compute the same faults, and everything a fault keeps (delay line, held value) is in
//! the cores' snapshots.
//!
//! Losses are drawn counter-based, not from a running stream: whether the message of step k on a
//! link is lost depends on (seed, link, k) alone, so a run restored at any step loses the same
//! messages as one that was never interrupted.

use std::collections::VecDeque;
use std::fmt;

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::limits::{
    out_of_range, out_of_range_int, MAX_BIAS, MAX_DELAY_STEPS, MAX_SIGMA, MAX_TORQUE,
};
use crate::noise::{NoiseSlot, NoiseSpec};
use crate::state::State;
use crate::Vec5;

/// The two links of the control loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Link {
    /// The measured state, plant (sensor) → controller.
    State,
    /// The input u, controller → plant.
    Control,
}

impl Link {
    pub fn name(&self) -> &'static str {
        match self {
            Link::State => "state",
            Link::Control => "control",
        }
    }
}

/// A side of the skid-steering platform: the right wheels take u1, the left ones u2 (docs/model.md §4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Right,
    Left,
}

impl Side {
    pub fn name(&self) -> &'static str {
        match self {
            Side::Right => "right",
            Side::Left => "left",
        }
    }

    /// The entry of u that drives this side.
    fn input(&self) -> usize {
        match self {
            Side::Right => 0,
            Side::Left => 1,
        }
    }
}

/// What the sensor measures: each entry of the state (q, ζ), named as the columns of the samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Measurement {
    X,
    Y,
    Theta,
    Phi1,
    Phi2,
    Q1,
    Q2,
    Eta1,
    Eta2,
    Eta3,
    Dq1,
    Dq2,
}

impl Measurement {
    /// In the order of [`State::to_array`].
    pub const ALL: [Measurement; 12] = [
        Measurement::X,
        Measurement::Y,
        Measurement::Theta,
        Measurement::Phi1,
        Measurement::Phi2,
        Measurement::Q1,
        Measurement::Q2,
        Measurement::Eta1,
        Measurement::Eta2,
        Measurement::Eta3,
        Measurement::Dq1,
        Measurement::Dq2,
    ];

    /// Its index in [`State::to_array`].
    pub fn index(&self) -> usize {
        *self as usize
    }

    pub fn name(&self) -> &'static str {
        const NAMES: [&str; 12] = [
            "x", "y", "theta", "phi1", "phi2", "q1", "q2", "eta1", "eta2", "eta3", "dq1", "dq2",
        ];
        NAMES[self.index()]
    }
}

/// One fault, from the step its event applies at until a [`FaultSlot`] clear (or the end).
/// A fault replaces an earlier one of the same slot.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Fault {
    /// What arrives at step k was sent at step k − steps. When the delay starts (or grows) the
    /// receiver holds the last value it received until the line has filled.
    LinkDelay { link: Link, steps: u32 },
    /// Each step's message is lost with this probability (drawn from (seed, link, step)); the
    /// receiver then holds the last value it received.
    LinkLoss {
        link: Link,
        probability: f64,
        seed: u64,
    },
    /// The measurement keeps the value it had at the step before the fault.
    SensorStuck { measurement: Measurement },
    /// A constant added to the measurement (in its unit).
    SensorBias { measurement: Measurement, bias: f64 },
    /// Extra zero-mean Gaussian noise of standard deviation σ on the measurement, from its own
    /// generator (model/src/noise.rs).
    SensorNoise {
        measurement: Measurement,
        sigma: f64,
        seed: u64,
    },
    /// Every actuator's torque clamped to ±limit [N m].
    Saturation { limit: f64 },
    /// One side's wheels get no torque.
    DriveLoss { side: Side },
    /// Joint 1 or 2's torque clamped to ±limit [N m].
    JointLimit { joint: u32, limit: f64 },
}

/// What a fault acts on, and so what a clear ends: its kind and its target.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum FaultSlot {
    LinkDelay(Link),
    LinkLoss(Link),
    SensorStuck(Measurement),
    SensorBias(Measurement),
    SensorNoise(Measurement),
    Saturation,
    DriveLoss(Side),
    JointLimit(u32),
}

/// A field that is out of range or not allowed: its name and what is wrong with it.
#[derive(Clone, Debug, PartialEq)]
pub struct FieldError {
    pub field: &'static str,
    pub message: String,
    /// Whether the message is about the field's value (it starts with the value), which
    /// displays as `field = message`, else `field: message`.
    pub about_value: bool,
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let separator = if self.about_value { " = " } else { ": " };
        write!(f, "{}{separator}{}", self.field, self.message)
    }
}

fn check(field: &'static str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), FieldError> {
    match out_of_range(v, lo, hi, unit) {
        None => Ok(()),
        Some(message) => Err(FieldError {
            field,
            message,
            about_value: true,
        }),
    }
}

fn check_int(field: &'static str, v: i64, lo: i64, hi: i64) -> Result<(), FieldError> {
    match out_of_range_int(v, lo, hi) {
        None => Ok(()),
        Some(message) => Err(FieldError {
            field,
            message,
            about_value: true,
        }),
    }
}

impl Fault {
    /// The kind's name, as scenario files and inject requests write it.
    pub fn kind(&self) -> &'static str {
        self.slot().kind()
    }

    pub fn slot(&self) -> FaultSlot {
        match *self {
            Fault::LinkDelay { link, .. } => FaultSlot::LinkDelay(link),
            Fault::LinkLoss { link, .. } => FaultSlot::LinkLoss(link),
            Fault::SensorStuck { measurement } => FaultSlot::SensorStuck(measurement),
            Fault::SensorBias { measurement, .. } => FaultSlot::SensorBias(measurement),
            Fault::SensorNoise { measurement, .. } => FaultSlot::SensorNoise(measurement),
            Fault::Saturation { .. } => FaultSlot::Saturation,
            Fault::DriveLoss { side } => FaultSlot::DriveLoss(side),
            Fault::JointLimit { joint, .. } => FaultSlot::JointLimit(joint),
        }
    }

    /// Checks every field against its range (NaN and infinities refused).
    pub fn validate(&self) -> Result<(), FieldError> {
        match *self {
            Fault::LinkDelay { steps, .. } => {
                check_int("steps", steps.into(), 0, MAX_DELAY_STEPS.into())
            }
            Fault::LinkLoss { probability, .. } => check("probability", probability, 0.0, 1.0, ""),
            Fault::SensorBias { bias, .. } => check("bias", bias, -MAX_BIAS, MAX_BIAS, ""),
            Fault::SensorNoise { sigma, .. } => check("sigma", sigma, 0.0, MAX_SIGMA, ""),
            Fault::Saturation { limit } => check("limit", limit, 0.0, MAX_TORQUE, " N m"),
            Fault::JointLimit { limit, .. } => {
                self.slot().validate()?;
                check("limit", limit, 0.0, MAX_TORQUE, " N m")
            }
            Fault::SensorStuck { .. } | Fault::DriveLoss { .. } => Ok(()),
        }
    }
}

impl FaultSlot {
    /// The kind's name, as scenario files and inject requests write it.
    pub fn kind(&self) -> &'static str {
        match self {
            FaultSlot::LinkDelay(_) => "link-delay",
            FaultSlot::LinkLoss(_) => "link-loss",
            FaultSlot::SensorStuck(_) => "sensor-stuck",
            FaultSlot::SensorBias(_) => "sensor-bias",
            FaultSlot::SensorNoise(_) => "sensor-noise",
            FaultSlot::Saturation => "saturation",
            FaultSlot::DriveLoss(_) => "drive-loss",
            FaultSlot::JointLimit(_) => "joint-limit",
        }
    }

    /// The joint must be 1 or 2; every other target is valid by its type.
    pub fn validate(&self) -> Result<(), FieldError> {
        match *self {
            FaultSlot::JointLimit(joint) => check_int("joint", joint.into(), 1, 2),
            _ => Ok(()),
        }
    }
}

/// The bits of the `faults` column of the samples (an integer stored as f64): which faults were
/// active at the step, and whether a message was lost on a link at that step.
pub mod flags {
    pub const STATE_DELAY: u32 = 1 << 0;
    pub const STATE_LOSS: u32 = 1 << 1;
    pub const CONTROL_DELAY: u32 = 1 << 2;
    pub const CONTROL_LOSS: u32 = 1 << 3;
    /// Some measurement is stuck (biased, noisier): sensor faults are flagged per kind.
    pub const SENSOR_STUCK: u32 = 1 << 4;
    pub const SENSOR_BIAS: u32 = 1 << 5;
    pub const SENSOR_NOISE: u32 = 1 << 6;
    pub const SATURATION: u32 = 1 << 7;
    pub const DRIVE_LOSS_RIGHT: u32 = 1 << 8;
    pub const DRIVE_LOSS_LEFT: u32 = 1 << 9;
    pub const JOINT1_LIMIT: u32 = 1 << 10;
    pub const JOINT2_LIMIT: u32 = 1 << 11;
    /// The state message of this step was lost (the controller held the last one).
    pub const STATE_LOST: u32 = 1 << 12;
    /// The control message of this step was lost (the plant held the last one).
    pub const CONTROL_LOST: u32 = 1 << 13;

    /// The fault bits with the kind and target they stand for (the lost bits are per step, not
    /// faults).
    pub const FAULTS: [(u32, &str, &str); 12] = [
        (STATE_DELAY, "link-delay", "state"),
        (STATE_LOSS, "link-loss", "state"),
        (CONTROL_DELAY, "link-delay", "control"),
        (CONTROL_LOSS, "link-loss", "control"),
        (SENSOR_STUCK, "sensor-stuck", ""),
        (SENSOR_BIAS, "sensor-bias", ""),
        (SENSOR_NOISE, "sensor-noise", ""),
        (SATURATION, "saturation", ""),
        (DRIVE_LOSS_RIGHT, "drive-loss", "right"),
        (DRIVE_LOSS_LEFT, "drive-loss", "left"),
        (JOINT1_LIMIT, "joint-limit", "1"),
        (JOINT2_LIMIT, "joint-limit", "2"),
    ];
}

/// A fault as scenario files (`[[faults]]`, with `from` and `to`) and inject requests (without
/// them) write it: its kind and the kind's parameters. One form for both, so that a fault reads
/// the same wherever it is given.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultTable {
    pub kind: String,
    /// Start [s] (scenario files only).
    pub from: Option<f64>,
    /// End [s], optional (scenario files only).
    pub to: Option<f64>,
    pub link: Option<Link>,
    /// A signed integer, so that a negative delay gets the range message, not a type error.
    pub steps: Option<i64>,
    pub probability: Option<f64>,
    pub seed: Option<u64>,
    pub measurement: Option<Measurement>,
    pub bias: Option<f64>,
    pub sigma: Option<f64>,
    pub side: Option<Side>,
    pub joint: Option<i64>,
    pub limit: Option<f64>,
}

/// The kinds and the parameters each takes (its target first).
const KINDS: [(&str, &[&str]); 8] = [
    ("link-delay", &["link", "steps"]),
    ("link-loss", &["link", "probability", "seed"]),
    ("sensor-stuck", &["measurement"]),
    ("sensor-bias", &["measurement", "bias"]),
    ("sensor-noise", &["measurement", "sigma", "seed"]),
    ("saturation", &["limit"]),
    ("drive-loss", &["side"]),
    ("joint-limit", &["joint", "limit"]),
];

impl FaultTable {
    /// The names of the parameters given.
    fn given(&self) -> impl Iterator<Item = &'static str> + '_ {
        [
            ("link", self.link.is_some()),
            ("steps", self.steps.is_some()),
            ("probability", self.probability.is_some()),
            ("seed", self.seed.is_some()),
            ("measurement", self.measurement.is_some()),
            ("bias", self.bias.is_some()),
            ("sigma", self.sigma.is_some()),
            ("side", self.side.is_some()),
            ("joint", self.joint.is_some()),
            ("limit", self.limit.is_some()),
        ]
        .into_iter()
        .filter_map(|(name, given)| given.then_some(name))
    }

    /// Checks the kind and that exactly the parameters in `allowed(kind's parameters)` are
    /// given (a missing one named with what it means).
    fn check_params(
        &self,
        allowed: impl Fn(&[&'static str]) -> Vec<&'static str>,
    ) -> Result<(), FieldError> {
        let Some((_, params)) = KINDS.iter().find(|(k, _)| *k == self.kind) else {
            let names: Vec<String> = KINDS.iter().map(|(k, _)| format!("\"{k}\"")).collect();
            return Err(FieldError {
                field: "kind",
                message: format!(
                    "\"{}\" is not a fault kind: allowed {}",
                    self.kind,
                    names.join(", ")
                ),
                about_value: false,
            });
        };
        let allowed = allowed(params);
        if let Some(extra) = self.given().find(|p| !allowed.contains(p)) {
            return Err(FieldError {
                field: extra,
                message: format!("not allowed for kind = \"{}\"", self.kind),
                about_value: false,
            });
        }
        let given: Vec<&str> = self.given().collect();
        if let Some(missing) = allowed.iter().find(|p| !given.contains(p)) {
            return Err(FieldError {
                field: missing,
                message: format!(
                    "missing: a {} fault needs {}",
                    self.kind,
                    allowed.join(", ")
                ),
                about_value: false,
            });
        }
        Ok(())
    }

    /// The fault the table describes, its fields checked.
    pub fn fault(&self) -> Result<Fault, FieldError> {
        self.check_params(|params| params.to_vec())?;
        let slot = self.slot_unchecked()?;
        let (steps, probability, seed, bias, sigma, limit) = (
            self.steps.unwrap_or(0),
            self.probability.unwrap_or(0.0),
            self.seed.unwrap_or(0),
            self.bias.unwrap_or(0.0),
            self.sigma.unwrap_or(0.0),
            self.limit.unwrap_or(0.0),
        );
        let fault = match slot {
            FaultSlot::LinkDelay(link) => {
                check_int("steps", steps, 0, MAX_DELAY_STEPS.into())?;
                Fault::LinkDelay {
                    link,
                    steps: steps as u32,
                }
            }
            FaultSlot::LinkLoss(link) => Fault::LinkLoss {
                link,
                probability,
                seed,
            },
            FaultSlot::SensorStuck(measurement) => Fault::SensorStuck { measurement },
            FaultSlot::SensorBias(measurement) => Fault::SensorBias { measurement, bias },
            FaultSlot::SensorNoise(measurement) => Fault::SensorNoise {
                measurement,
                sigma,
                seed,
            },
            FaultSlot::Saturation => Fault::Saturation { limit },
            FaultSlot::DriveLoss(side) => Fault::DriveLoss { side },
            FaultSlot::JointLimit(joint) => Fault::JointLimit { joint, limit },
        };
        fault.validate()?;
        Ok(fault)
    }

    /// The slot the table names, for a clear: the kind and its target only.
    pub fn slot(&self) -> Result<FaultSlot, FieldError> {
        self.check_params(|params| params[..1].to_vec())?;
        self.slot_unchecked()
    }

    /// The slot of a table whose kind and parameters were checked.
    fn slot_unchecked(&self) -> Result<FaultSlot, FieldError> {
        // The target is present: `check_params` made sure of it.
        let (link, measurement, side) = (
            self.link.unwrap_or(Link::State),
            self.measurement.unwrap_or(Measurement::X),
            self.side.unwrap_or(Side::Right),
        );
        let slot = match self.kind.as_str() {
            "link-delay" => FaultSlot::LinkDelay(link),
            "link-loss" => FaultSlot::LinkLoss(link),
            "sensor-stuck" => FaultSlot::SensorStuck(measurement),
            "sensor-bias" => FaultSlot::SensorBias(measurement),
            "sensor-noise" => FaultSlot::SensorNoise(measurement),
            "saturation" => FaultSlot::Saturation,
            "drive-loss" => FaultSlot::DriveLoss(side),
            _ => {
                let joint = self.joint.unwrap_or(0);
                check_int("joint", joint, 1, 2)?;
                FaultSlot::JointLimit(joint as u32)
            }
        };
        Ok(slot)
    }
}

/// Whether the message of step k on `link` is lost: a uniform draw u ∈ [0, 1) from ChaCha8
/// seeded with `seed`, on the link's stream, at word position 2k (one u64 per step), and lost
/// when u < p. Counter-based, so independent of where a run was restored.
pub fn is_lost(seed: u64, link: Link, k: u64, probability: f64) -> bool {
    const SCALE: f64 = 1.0 / (1u64 << 53) as f64;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(link as u64);
    rng.set_word_pos(2 * u128::from(k));
    ((rng.next_u64() >> 11) as f64 * SCALE) < probability
}

/// The OR of the bits that are on.
fn bits<const N: usize>(pairs: [(u32, bool); N]) -> u32 {
    pairs
        .into_iter()
        .filter_map(|(bit, on)| on.then_some(bit))
        .fold(0, |a, b| a | b)
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
struct Loss {
    probability: f64,
    seed: u64,
}

/// The faults of one link and what they keep: the delay line and the last value delivered
/// (kept also without a fault, so that a loss or a delay starting later holds the right value).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinkFaults<T> {
    link: Link,
    delay: u32,
    loss: Option<Loss>,
    /// The last values sent, oldest first, at most `delay` of them between two steps.
    line: VecDeque<T>,
    last: Option<T>,
    /// Whether the message of the last step was lost.
    lost: bool,
}

impl<T: Copy> LinkFaults<T> {
    pub fn new(link: Link) -> Self {
        LinkFaults {
            link,
            delay: 0,
            loss: None,
            line: VecDeque::new(),
            last: None,
            lost: false,
        }
    }

    /// Sets or clears (None) a fault of this link; others are ignored.
    pub fn apply(&mut self, slot: FaultSlot, fault: Option<&Fault>) {
        match (slot, fault) {
            (FaultSlot::LinkDelay(l), f) if l == self.link => {
                self.delay = match f {
                    Some(Fault::LinkDelay { steps, .. }) => (*steps).min(MAX_DELAY_STEPS),
                    _ => 0,
                };
                // A shorter delay drops the oldest values: what arrives next was sent `delay`
                // steps before it.
                while self.line.len() > self.delay as usize {
                    self.line.pop_front();
                }
            }
            (FaultSlot::LinkLoss(l), f) if l == self.link => {
                self.loss = match f {
                    Some(&Fault::LinkLoss {
                        probability, seed, ..
                    }) => Some(Loss { probability, seed }),
                    _ => None,
                };
            }
            _ => {}
        }
    }

    /// What the receiver gets at step k when `sent` is sent: `sent` without a fault, else the
    /// value sent `delay` steps before, or the last value delivered while the delay line fills
    /// and when the message is lost. Before anything was delivered there is nothing to hold:
    /// `sent` is delivered.
    pub fn pass(&mut self, k: u64, sent: T) -> T {
        let arrived = if self.delay == 0 {
            Some(sent)
        } else {
            self.line.push_back(sent);
            if self.line.len() > self.delay as usize {
                self.line.pop_front()
            } else {
                None
            }
        };
        self.lost = self
            .loss
            .is_some_and(|l| is_lost(l.seed, self.link, k, l.probability));
        let delivered = match arrived {
            Some(v) if !self.lost => v,
            _ => self.last.unwrap_or(sent),
        };
        self.last = Some(delivered);
        delivered
    }

    /// The [`flags`] of this link in the last step.
    pub fn flags(&self) -> u32 {
        let (delay, loss, lost) = match self.link {
            Link::State => (flags::STATE_DELAY, flags::STATE_LOSS, flags::STATE_LOST),
            Link::Control => (
                flags::CONTROL_DELAY,
                flags::CONTROL_LOSS,
                flags::CONTROL_LOST,
            ),
        };
        bits([
            (delay, self.delay > 0),
            (loss, self.loss.is_some()),
            (lost, self.lost),
        ])
    }
}

/// The sensor's faults: per measurement a stuck flag, a bias and an extra noise generator, and
/// the last output (what a stuck measurement keeps).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SensorFaults {
    stuck: [bool; 12],
    bias: [Option<f64>; 12],
    noise: [NoiseSlot; 12],
    last: Option<[f64; 12]>,
}

impl SensorFaults {
    pub fn apply(&mut self, slot: FaultSlot, fault: Option<&Fault>) {
        match (slot, fault) {
            (FaultSlot::SensorStuck(m), f) => self.stuck[m.index()] = f.is_some(),
            (FaultSlot::SensorBias(m), Some(&Fault::SensorBias { bias, .. })) => {
                self.bias[m.index()] = Some(bias)
            }
            (FaultSlot::SensorBias(m), _) => self.bias[m.index()] = None,
            (FaultSlot::SensorNoise(m), f) => {
                let sigma_seed = match f {
                    Some(&Fault::SensorNoise { sigma, seed, .. }) => (sigma, seed),
                    _ => (0.0, 0),
                };
                self.noise[m.index()].set(NoiseSpec {
                    sigma: sigma_seed.0,
                    seed: sigma_seed.1,
                });
            }
            _ => {}
        }
    }

    /// The faulty measurement from the fault-free one: extra noise (drawn in measurement
    /// order, for the channels that are on), then the bias, then a stuck measurement replaced
    /// by its last output.
    pub fn measure(&mut self, clean: &State) -> State {
        let mut m = clean.to_array();
        for i in 0..m.len() {
            // Only what a fault changes is touched (adding a 0 would turn −0 into +0).
            if self.noise[i].is_on() {
                m[i] += self.noise[i].draw();
            }
            if let Some(b) = self.bias[i] {
                m[i] += b;
            }
            if let (true, Some(last)) = (self.stuck[i], self.last) {
                m[i] = last[i];
            }
        }
        self.last = Some(m);
        State::from_array(m)
    }

    /// The [`flags`] of the sensor faults that are set.
    pub fn flags(&self) -> u32 {
        bits([
            (flags::SENSOR_STUCK, self.stuck.iter().any(|&s| s)),
            (flags::SENSOR_BIAS, self.bias.iter().any(Option::is_some)),
            (flags::SENSOR_NOISE, self.noise.iter().any(NoiseSlot::is_on)),
        ])
    }
}

/// The actuators' faults.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ActuatorFaults {
    saturation: Option<f64>,
    /// Right, left.
    drive_lost: [bool; 2],
    /// Joints 1, 2.
    joint_limit: [Option<f64>; 2],
}

/// v clamped to ±limit; a NaN stays NaN, so a diverging controller is still detected.
fn clamp(v: f64, limit: f64) -> f64 {
    if v.abs() > limit {
        limit.copysign(v)
    } else {
        v
    }
}

impl ActuatorFaults {
    pub fn apply(&mut self, slot: FaultSlot, fault: Option<&Fault>) {
        match (slot, fault) {
            (FaultSlot::Saturation, Some(&Fault::Saturation { limit })) => {
                self.saturation = Some(limit)
            }
            (FaultSlot::Saturation, _) => self.saturation = None,
            (FaultSlot::DriveLoss(side), f) => self.drive_lost[side.input()] = f.is_some(),
            (FaultSlot::JointLimit(j @ 1..=2), f) => {
                self.joint_limit[j as usize - 1] = match f {
                    Some(&Fault::JointLimit { limit, .. }) => Some(limit),
                    _ => None,
                };
            }
            _ => {}
        }
    }

    /// The input the actuators apply for the commanded `u`: u_v is always 0 (no actuator), a
    /// lost side's torque is 0, the others are clamped by the saturation and the joint limits.
    pub fn actuate(&self, u: &Vec5) -> Vec5 {
        let mut a = *u;
        a[2] = 0.0;
        if let Some(limit) = self.saturation {
            for i in [0, 1, 3, 4] {
                a[i] = clamp(a[i], limit);
            }
        }
        for (side, lost) in self.drive_lost.iter().enumerate() {
            if *lost {
                a[side] = 0.0;
            }
        }
        for (j, limit) in self.joint_limit.iter().enumerate() {
            if let Some(limit) = limit {
                a[3 + j] = clamp(a[3 + j], *limit);
            }
        }
        a
    }

    pub fn flags(&self) -> u32 {
        bits([
            (flags::SATURATION, self.saturation.is_some()),
            (flags::DRIVE_LOSS_RIGHT, self.drive_lost[0]),
            (flags::DRIVE_LOSS_LEFT, self.drive_lost[1]),
            (flags::JOINT1_LIMIT, self.joint_limit[0].is_some()),
            (flags::JOINT2_LIMIT, self.joint_limit[1].is_some()),
        ])
    }
}
