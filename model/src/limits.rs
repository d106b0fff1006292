//! Every value range a scenario, an event or a fault may take, in one place: the scenario file's
//! checks, those of events and faults (which also arrive over the network, injected) and the
//! Python client's (through its binding) all read them here, so that a message, a check and a
//! client agree.

/// Longest run [s].
pub const MAX_DURATION: f64 = 1.0e6;
/// Longest control period [s].
pub const MAX_DT: f64 = 0.1;
/// Most RK4 substeps per control period.
pub const MAX_SUBSTEPS: i64 = 1000;
/// Largest controller gain.
pub const MAX_GAIN: f64 = 1.0e6;
/// Largest friction coefficient (a1, a2, and their estimates).
pub const MAX_FRICTION: f64 = 5.0;
/// Largest noise standard deviation.
pub const MAX_SIGMA: f64 = 10.0;
/// Largest disturbance force component [N].
pub const MAX_FORCE: f64 = 1.0e5;
/// Largest coordinate of a position [m].
pub const MAX_POSITION: f64 = 1.0e6;
/// Largest speed of the initial state or of a path [m/s, rad/s].
pub const MAX_SPEED: f64 = 100.0;
/// Largest link delay, in steps: the delay line holds one value per step.
pub const MAX_DELAY_STEPS: u32 = 10_000;
/// Largest sensor bias, in the measurement's unit.
pub const MAX_BIAS: f64 = 1.0e3;
/// Largest torque limit [N m].
pub const MAX_TORQUE: f64 = 1.0e5;

/// Why `v` is not in [lo, hi] (a NaN or an infinity never is), or None; `unit` follows the
/// range in the message.
pub fn out_of_range(v: f64, lo: f64, hi: f64, unit: &str) -> Option<String> {
    (!(v.is_finite() && (lo..=hi).contains(&v)))
        .then(|| format!("{v} is out of range: allowed [{lo}, {hi}]{unit}"))
}

/// Why the integer `v` is not in lo..=hi, or None.
pub fn out_of_range_int(v: i64, lo: i64, hi: i64) -> Option<String> {
    (!(lo..=hi).contains(&v)).then(|| format!("{v} is out of range: allowed {lo} to {hi}"))
}
