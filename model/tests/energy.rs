//! Energy (docs/model.md §2, §5, §6). Without friction, input and gravity the reduced equations
//! conserve the kinetic energy (the constraint forces do no work and Ṁ* = C* + C*ᵀ), so the RK4
//! plant keeps it to its fourth order; the terrain forces only ever take energy out.
//!
//! The energy is computed on the 7-coordinate path (T = ½ q̇ᵀ M q̇ at q̇ = Ḡ ζ, V = m2 g ℓ sin q2),
//! independently of the reduced matrices the plant integrates with.

use skidsim_model::inertia::{kinetic_energy, potential_energy};
use skidsim_model::kinematics::qdot;
use skidsim_model::params::Constants;
use skidsim_model::plant::{integrate_period, Environment};
use skidsim_model::state::State;
use skidsim_model::terrain::Friction;
use skidsim_model::{Vec5, Vec7};

fn energy(k: &Constants, s: &State) -> f64 {
    kinetic_energy(k, &s.q, &qdot(k, s.q[2], &s.zeta)) + potential_energy(k, &s.q)
}

/// Platform driving, turning and skidding, both arm joints moving.
fn moving_state() -> State {
    State {
        q: Vec7::from([1.0, -2.0, 0.3, 0.0, 0.0, 0.5, 0.4]),
        zeta: Vec5::new(1.2, -0.4, 0.3, 1.5, -0.8),
    }
}

fn environment(a: Friction) -> Environment {
    Environment {
        friction: a,
        disturbance: [0.0; 3],
    }
}

/// The energies along `duration` seconds with u = 0, in periods of `dt` of `substeps` RK4 steps.
fn energies(k: &Constants, a: Friction, dt: f64, substeps: u32, duration: f64) -> Vec<f64> {
    let env = environment(a);
    let mut s = moving_state();
    let mut e = vec![energy(k, &s)];
    for _ in 0..(duration / dt).round() as usize {
        s = integrate_period(k, &s, &Vec5::zeros(), &env, dt, substeps);
        e.push(energy(k, &s));
    }
    e
}

/// The largest |E(t) − E(0)| / E(0) over 10 s of free motion with RK4 steps of h.
fn free_drift(h: f64, substeps: u32) -> f64 {
    let k = Constants {
        g: 0.0,
        ..Constants::default()
    };
    let e = energies(
        &k,
        Friction::new(0.0, 0.0),
        h * f64::from(substeps),
        substeps,
        10.0,
    );
    e.iter().map(|v| (v - e[0]).abs()).fold(0.0, f64::max) / e[0]
}

#[test]
fn free_motion_conserves_kinetic_energy_to_fourth_order() {
    // Measured: 5.1e-8, 3.4e-9, 2.2e-10 for h = 20, 10, 5 ms (ratios 15.1, 15.5).
    let drifts: Vec<f64> = [0.02, 0.01, 0.005].map(|h| free_drift(h, 1)).to_vec();
    for pair in drifts.windows(2) {
        let ratio = pair[0] / pair[1];
        assert!(
            (14.0..=18.0).contains(&ratio),
            "halving h divides the drift by {ratio}, not 16: {drifts:?}"
        );
    }
    // The plant's own step (1 ms in 4 substeps): measured 1.4e-14, the round-off of E.
    let production = free_drift(0.001 / 4.0, 4);
    assert!(production <= 1e-13, "drift {production:e} at h = 0.25 ms");
}

/// With the paper's two terrains, gravity on and u = 0, T + V falls at every step.
#[test]
fn friction_never_adds_energy() {
    let k = Constants::default();
    for a in [Friction::new(0.9, 0.1), Friction::new(0.6, 0.4)] {
        let e = energies(&k, a, 0.001, 4, 5.0);
        // Measured with a = (0.9, 0.1): every step loses at least 4.6e-5 J (the round-off of
        // E is 3e-14 J), and the 5 s lose 129 J of 155 J.
        let rise = e.windows(2).map(|w| w[1] - w[0]).fold(f64::MIN, f64::max);
        assert!(rise < 0.0, "{a:?}: energy rose by {rise:e} J in one step");
        let lost = e[0] - e.last().unwrap();
        assert!(
            lost > 0.5 * e[0],
            "{a:?}: friction took only {lost} J of {} J",
            e[0]
        );
    }
}
