//! Structural properties of the model (docs/model.md §3, §4, §6): the auxiliary velocities satisfy
//! the constraints (A G = 0), B* = Ḡᵀ B̄ is the diagonal §4 states, and Property 1 of the paper
//! (Ṁ* = C* + C*ᵀ, so C_K = 0) holds along a simulated motion.
//!
//! M against a finite difference of T and Ṁ = C + Cᵀ in 7 coordinates are unit tests of
//! `inertia.rs`; the closed-form M*, C* against their definitions are unit tests of `reduced`.

mod common;

use nalgebra::{Matrix5, SMatrix, Vector5};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skidsim_model::kinematics::{constraint_matrix, g_matrix, gbar, qdot};
use skidsim_model::params::Constants;
use skidsim_model::plant::integrate_period;
use skidsim_model::reduced::{bstar_diag, cstar, mstar, ArmAngles};
use skidsim_model::runner::InProcessRun;
use skidsim_model::sample::Sample;
use skidsim_model::Vec5;

/// Headings to test at: the quadrant boundaries and seeded random ones over several turns.
fn headings() -> Vec<f64> {
    use std::f64::consts::{FRAC_PI_2, PI};
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut thetas = vec![0.0, FRAC_PI_2, PI, -FRAC_PI_2, -PI, 2.0 * PI];
    thetas.extend((0..200).map(|_| rng.random_range(-20.0..20.0)));
    thetas
}

#[test]
fn auxiliary_velocities_satisfy_the_constraints() {
    let k = Constants::default();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for theta in headings() {
        let a = constraint_matrix(&k, theta);
        let g = g_matrix(&k, theta);
        let ag = (a * g).abs().max();
        assert!(ag <= 1e-15, "|A G| = {ag:e} at θ = {theta}");
        // Not vacuous: A has rank 2 and G rank 3, so G's columns span A's whole null space.
        let a_gram = (a * a.transpose()).determinant();
        let g_gram = (g.transpose() * g).determinant();
        assert!(a_gram > 0.1 && g_gram > 1.0, "rank lost at θ = {theta}");
        // The plant's q̇ (formed without Ḡ) is Ḡ ζ.
        let zeta = Vec5::from_fn(|_, _| rng.random_range(-2.0..2.0));
        let diff = (gbar(&k, theta) * zeta - qdot(&k, theta, &zeta))
            .abs()
            .max();
        assert!(diff <= 1e-14, "Ḡ ζ − q̇ = {diff:e} at θ = {theta}");
    }
}

/// B̄(θ) = blockdiag(B, I₂) with B's columns e4, e5 and (−sin θ, cos θ, 0, 0, 0) (docs/model.md §4).
fn b_bar(theta: f64) -> SMatrix<f64, 7, 5> {
    let mut b = SMatrix::<f64, 7, 5>::zeros();
    b[(3, 0)] = 1.0;
    b[(4, 1)] = 1.0;
    b[(0, 2)] = -theta.sin();
    b[(1, 2)] = theta.cos();
    b[(5, 3)] = 1.0;
    b[(6, 4)] = 1.0;
    b
}

#[test]
fn bstar_is_gbar_transpose_bbar() {
    let k = Constants::default();
    let two_over_r = 2.0 / k.r;
    let expected = Matrix5::from_diagonal(&Vector5::new(two_over_r, two_over_r, 1.0, 1.0, 1.0));
    assert_eq!(Matrix5::from_diagonal(&bstar_diag(&k)), expected);
    for theta in headings() {
        let bstar = gbar(&k, theta).transpose() * b_bar(theta);
        let diff = (bstar - expected).abs().max();
        assert!(diff <= 1e-14, "|Ḡᵀ B̄ − B*| = {diff:e} at θ = {theta}");
    }
}

/// The largest |C_K| = ½ |Ṁ* − C* − C*ᵀ| over the samples, with Ṁ* by a central difference of
/// half-width h in time, the plant integrated forward and backward from each sample under its
/// held input (so the motion is smooth across the difference), and the largest |Ṁ*| seen.
fn largest_c_k(samples: &[Sample], h: f64) -> (f64, f64) {
    let k = Constants::default();
    let mstar_at = |q: &nalgebra::SVector<f64, 7>| mstar(&k, &ArmAngles::of(q));
    let (mut c_k_max, mut mdot_max) = (0.0f64, 0.0f64);
    for s in samples {
        let u = &s.control.terms.u;
        let ahead = integrate_period(&k, &s.state, u, &s.env, h, 1);
        let behind = integrate_period(&k, &s.state, u, &s.env, -h, 1);
        let mdot = (mstar_at(&ahead.q) - mstar_at(&behind.q)) / (2.0 * h);
        let c = cstar(&k, &ArmAngles::of(&s.state.q), &s.state.zeta);
        c_k_max = c_k_max.max(((mdot - c - c.transpose()) * 0.5).abs().max());
        mdot_max = mdot_max.max(mdot.abs().max());
    }
    (c_k_max, mdot_max)
}

/// Property 1 (docs/model.md §6): C_K = ½(Ṁ* − C* − C*ᵀ) = 0 along the first 10 s of the paper run
/// (the start transient, the arm settling, the platform swinging), every 10th step.
#[test]
fn c_k_vanishes_along_a_simulated_motion() {
    let sc = common::scenario("paper");
    let mut run = InProcessRun::new(&sc);
    let samples: Vec<Sample> = std::iter::from_fn(|| run.step())
        .take(10_000)
        .map(|s| s.expect("finite"))
        .step_by(10)
        .collect();
    let (c_k, mdot_max) = largest_c_k(&samples, 1e-5);
    let (c_k_coarse, _) = largest_c_k(&samples, 2e-5);
    // Measured: max |Ṁ*| ≈ 42, max |C_K| ≈ 3.6e-6 at h = 1e-5 (8.5e-8 of max |Ṁ*|), and 4× that
    // at every doubling of h from 1e-5 to 1e-3: the residual is the difference's own O(h²)
    // error. A wrong entry of C* would leave a residual that does not shrink with h.
    assert!(mdot_max > 1.0, "the motion hardly moves M*: {mdot_max:e}");
    assert!(
        c_k <= 1.5e-7 * mdot_max,
        "max |C_K| = {c_k:e}, max |Ṁ*| = {mdot_max:e}"
    );
    let ratio = c_k_coarse / c_k;
    assert!(
        (3.5..=4.5).contains(&ratio),
        "C_K residual does not shrink as h²: ratio {ratio}"
    );
}
