//! Seeded Gaussian noise (docs/model.md §9): each channel has its own ChaCha8 generator, so a seed
//! gives the same stream on every platform, and draws once per step while it is on.
//!
//! A draw is Box–Muller on two 53-bit uniforms from the generator, with the `libm` functions:
//! z = √(−2 ln(1 − u1)) cos(2π u2). The order of draws within a step is fixed: the sensor draws
//! η1 then η2, the controller draws n3.

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::trig::{cos, ln};

/// The noise channels of docs/model.md §9.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseChannel {
    /// Additive noise on the measured η1 the controller reads [m/s].
    Eta1,
    /// Additive noise on the measured η2 the controller reads [m/s].
    Eta2,
    /// Noise n3 on the η3r integration [m/s²].
    Eta3r,
}

impl NoiseChannel {
    pub const ALL: [NoiseChannel; 3] =
        [NoiseChannel::Eta1, NoiseChannel::Eta2, NoiseChannel::Eta3r];

    pub fn name(&self) -> &'static str {
        match self {
            NoiseChannel::Eta1 => "eta1",
            NoiseChannel::Eta2 => "eta2",
            NoiseChannel::Eta3r => "eta3r",
        }
    }
}

/// A channel's setting: standard deviation and seed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseSpec {
    pub sigma: f64,
    pub seed: u64,
}

/// A running noise source: zero-mean Gaussian of standard deviation σ.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GaussianNoise {
    sigma: f64,
    rng: ChaCha8Rng,
}

impl GaussianNoise {
    pub fn new(spec: NoiseSpec) -> Self {
        GaussianNoise {
            sigma: spec.sigma,
            rng: ChaCha8Rng::seed_from_u64(spec.seed),
        }
    }

    /// One sample of N(0, σ²).
    pub fn draw(&mut self) -> f64 {
        const SCALE: f64 = 1.0 / (1u64 << 53) as f64;
        let u1 = (self.rng.next_u64() >> 11) as f64 * SCALE;
        let u2 = (self.rng.next_u64() >> 11) as f64 * SCALE;
        self.sigma * (-2.0 * ln(1.0 - u1)).sqrt() * cos(2.0 * std::f64::consts::PI * u2)
    }
}

/// An optional noise channel: off (no draws) until a spec with σ > 0 is set.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct NoiseSlot(Option<GaussianNoise>);

impl NoiseSlot {
    pub fn set(&mut self, spec: NoiseSpec) {
        self.0 = (spec.sigma > 0.0).then(|| GaussianNoise::new(spec));
    }

    pub fn is_on(&self) -> bool {
        self.0.is_some()
    }

    /// The next sample, or 0 without drawing when the channel is off.
    pub fn draw(&mut self) -> f64 {
        self.0.as_mut().map_or(0.0, GaussianNoise::draw)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_plausible_moments() {
        let spec = NoiseSpec {
            sigma: 0.1,
            seed: 7,
        };
        let mut a = GaussianNoise::new(spec);
        let mut b = GaussianNoise::new(spec);
        let xs: Vec<f64> = (0..100_000).map(|_| a.draw()).collect();
        assert!(xs.iter().all(|&x| x.to_bits() == b.draw().to_bits()));
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(mean.abs() < 1e-3, "mean {mean}");
        assert!((var.sqrt() - 0.1).abs() < 1e-3, "std {}", var.sqrt());
    }

    #[test]
    fn an_off_channel_draws_nothing() {
        let mut slot = NoiseSlot::default();
        assert_eq!(slot.draw(), 0.0);
        slot.set(NoiseSpec {
            sigma: 0.0,
            seed: 1,
        });
        assert_eq!(slot.draw(), 0.0);
    }
}
