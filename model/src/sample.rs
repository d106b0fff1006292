//! The record of one step, its CSV columns and the run digest.
//!
//! # The digest
//! SHA-256 over every sample in step order; a sample contributes its step as a little-endian
//! u64 followed by each value of [`Sample::values`] (in [`Sample::COLUMNS`] order, after `step`)
//! as the little-endian bytes of its IEEE-754 bit pattern. The in-process runner and the
//! distributed recorder build the same [`Sample`] and so the same digest.
//!
//! A sample is 7 blocks of SHA-256 (8 + 56 × 8 = 448 bytes), so between samples the hash has no
//! partial block and its whole state is its eight words and the count of samples, which a
//! [`RunDigest`] serialises as: a run's recorder saves it with each kept checkpoint, and a fork
//! from there goes on hashing instead of hashing the prefix again.

use serde::{Deserialize, Serialize};
use sha2::digest::generic_array::GenericArray;

use crate::controller::ControllerOutput;
use crate::plant::Environment;
use crate::state::State;
use crate::trajectory::Reference;

/// Everything recorded at step k.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub step: u64,
    pub t: f64,
    /// The true plant state at t_k.
    pub state: State,
    pub reference: Reference,
    /// The controller's output, with the measured state it used (`*_meas` columns).
    pub control: ControllerOutput,
    /// The environment the plant integrates step k in.
    pub env: Environment,
    /// The input the plant applied over the step, (u1, u2, τ1, τ2) (`*_applied` columns).
    pub applied: [f64; 4],
    /// The [`crate::faults::flags`] of every core in this step (the `faults` column, an integer
    /// below 2^14 stored as f64).
    pub faults: u32,
}

impl Sample {
    /// Column names of [`Sample::values`], in order.
    pub const COLUMNS: [&'static str; 55] = [
        "t",
        "x",
        "y",
        "theta",
        "phi1",
        "phi2",
        "q1",
        "q2",
        "eta1",
        "eta2",
        "eta3",
        "dq1",
        "dq2",
        "x_meas",
        "y_meas",
        "theta_meas",
        "phi1_meas",
        "phi2_meas",
        "q1_meas",
        "q2_meas",
        "eta1_meas",
        "eta2_meas",
        "eta3_meas",
        "dq1_meas",
        "dq2_meas",
        "x_d",
        "y_d",
        "theta_d",
        "v_d",
        "omega_d",
        "q1_d",
        "q2_d",
        "e_x",
        "e_y",
        "e_theta",
        "e_q1",
        "e_q2",
        "u1",
        "u2",
        "u_v",
        "tau1",
        "tau2",
        "eta3r",
        "a1",
        "a2",
        "ahat1",
        "ahat2",
        "eps_eta1",
        "eps_eta2",
        "eps_eta3",
        "u1_applied",
        "u2_applied",
        "tau1_applied",
        "tau2_applied",
        "faults",
    ];

    /// The sample's values in [`Sample::COLUMNS`] order.
    pub fn values(&self) -> [f64; 55] {
        let s = self.state.to_array();
        let m = self.control.measured.to_array();
        let r = &self.reference;
        let c = &self.control.terms;
        let u = &c.u;
        [
            self.t,
            s[0],
            s[1],
            s[2],
            s[3],
            s[4],
            s[5],
            s[6],
            s[7],
            s[8],
            s[9],
            s[10],
            s[11],
            m[0],
            m[1],
            m[2],
            m[3],
            m[4],
            m[5],
            m[6],
            m[7],
            m[8],
            m[9],
            m[10],
            m[11],
            r.x_d,
            r.y_d,
            r.theta_d,
            r.v_d,
            r.omega_d,
            r.q_rd[0],
            r.q_rd[1],
            c.e_x,
            c.e_y,
            c.e_theta,
            c.e_q[0],
            c.e_q[1],
            u[0],
            u[1],
            u[2],
            u[3],
            u[4],
            self.control.eta3r,
            self.env.friction.a1,
            self.env.friction.a2,
            self.control.ahat.a1,
            self.control.ahat.a2,
            self.env.disturbance[0],
            self.env.disturbance[1],
            self.env.disturbance[2],
            self.applied[0],
            self.applied[1],
            self.applied[2],
            self.applied[3],
            f64::from(self.faults),
        ]
    }
}

/// The running digest of a run's samples.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunDigest {
    /// SHA-256's state after the samples so far.
    state: [u32; 8],
    samples: u64,
}

/// The bytes a sample adds to the hash: its step, then its values' bits.
const SAMPLE_BYTES: usize = 8 * (1 + Sample::COLUMNS.len());
const BLOCK: usize = 64;
const _: () = assert!(SAMPLE_BYTES % BLOCK == 0, "a sample is whole blocks");
type Block = GenericArray<u8, sha2::digest::consts::U64>;

/// SHA-256's initial state (FIPS 180-4, 5.3.3).
const INITIAL: [u32; 8] = [
    0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19,
];

impl Default for RunDigest {
    fn default() -> Self {
        RunDigest {
            state: INITIAL,
            samples: 0,
        }
    }
}

impl RunDigest {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn add(&mut self, sample: &Sample) {
        self.add_values(sample.step, &sample.values());
    }

    /// Adds a sample given as its step and [`Sample::values`] (a row read back from a file).
    pub fn add_values(&mut self, step_of_sample: u64, sample: &[f64; Sample::COLUMNS.len()]) {
        let mut blocks = [Block::default(); SAMPLE_BYTES / BLOCK];
        let words = std::iter::once(step_of_sample).chain(sample.iter().map(|v| v.to_bits()));
        for (i, word) in words.enumerate() {
            let (block, at) = (8 * i / BLOCK, 8 * i % BLOCK);
            blocks[block][at..at + 8].copy_from_slice(&word.to_le_bytes());
        }
        sha2::compress256(&mut self.state, &blocks);
        self.samples += 1;
    }

    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// The digest as 64 lowercase hex digits.
    pub fn hex(&self) -> String {
        // The message is whole blocks, so its padding is one block: the bit 1, zeros, and the
        // message's length in bits, big-endian.
        let mut padding = Block::default();
        padding[0] = 0x80;
        let bits = self.samples * SAMPLE_BYTES as u64 * 8;
        padding[BLOCK - 8..].copy_from_slice(&bits.to_be_bytes());
        let mut state = self.state;
        sha2::compress256(&mut state, &[padding]);
        state.iter().map(|w| format!("{w:08x}")).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sha2::{Digest as _, Sha256};

    /// The digest is SHA-256 of the samples' bytes, and one carried through its serialised
    /// state goes on to the same digest.
    #[test]
    fn the_digest_is_sha256_of_the_samples_and_resumes_from_its_state() {
        let mut digest = RunDigest::new();
        let mut bytes = Vec::new();
        let mut values = [0.0; Sample::COLUMNS.len()];
        for step in 0..5u64 {
            assert_eq!(
                digest.hex(),
                hex(&Sha256::digest(&bytes)),
                "after {step} samples"
            );
            for (i, v) in values.iter_mut().enumerate() {
                *v = (step as f64 + 1.0) * (i as f64 - 20.5) / 3.0;
            }
            values[3] = f64::NAN;
            values[4] = -0.0;
            bytes.extend_from_slice(&step.to_le_bytes());
            for v in &values {
                bytes.extend_from_slice(&v.to_bits().to_le_bytes());
            }
            let saved = serde_json::to_string(&digest).unwrap();
            digest = serde_json::from_str(&saved).unwrap();
            digest.add_values(step, &values);
        }
        assert_eq!(digest.samples(), 5);
        assert_eq!(digest.hex(), hex(&Sha256::digest(&bytes)));
    }

    fn hex(bytes: &[u8]) -> String {
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    }
}
