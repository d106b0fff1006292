//! The plant: the reduced equations of motion integrated with classical RK4 over N_sub equal
//! substeps per control period, the input held (zero-order hold) (docs/model.md §6, §9). The input
//! reaches it through the control link and the actuators, with their faults
//! ([`crate::faults`]).

use nalgebra::{Matrix5, Vector3};
use serde::{Deserialize, Serialize};

use crate::core::Core;
use crate::events::Event;
use crate::faults::{ActuatorFaults, Link, LinkFaults};
use crate::kinematics::qdot;
use crate::params::Constants;
use crate::reduced::{bstar_diag, cstar, dstar, mstar, ArmAngles};
use crate::state::{State, Vec12};
use crate::terrain::{friction_regressor, Friction};
use crate::Vec5;

/// What the plant integrates with, besides its state: held over a period.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Environment {
    /// The true terrain friction.
    pub friction: Friction,
    /// ε on the η1, η2, η3 rows of the reduced equations [N, N, N].
    pub disturbance: [f64; 3],
}

/// d(q, ζ)/dt at a state, for the input `u` (its u_v entry is ignored: the plant has no
/// actuator for it).
///
/// ζ̇ = M*⁻¹ (B* u − C* ζ − D* − Y_F a − ε); q̇ = Ḡ ζ. A state where M* is not positive definite
/// (only reachable through non-finite numbers) gives a NaN derivative.
pub fn state_derivative(k: &Constants, x: &Vec12, u: &Vec5, env: &Environment) -> Vec12 {
    let q = x.fixed_rows::<7>(0).into_owned();
    let zeta = x.fixed_rows::<5>(7).into_owned();
    let arm = ArmAngles::of(&q);
    let mut u_applied = *u;
    u_applied[2] = 0.0;
    let eps = Vector3::from(env.disturbance);
    let rhs = bstar_diag(k).component_mul(&u_applied)
        - cstar(k, &arm, &zeta) * zeta
        - dstar(k, &arm)
        - friction_regressor(k, &zeta) * env.friction.as_vector()
        - Vec5::new(eps[0], eps[1], eps[2], 0.0, 0.0);
    let zeta_dot = solve_spd(&mstar(k, &arm), &rhs).unwrap_or(Vec5::repeat(f64::NAN));
    let mut dx = Vec12::zeros();
    dx.fixed_rows_mut::<7>(0).copy_from(&qdot(k, q[2], &zeta));
    dx.fixed_rows_mut::<5>(7).copy_from(&zeta_dot);
    dx
}

/// Solves A x = b for a symmetric positive definite A by A = L D Lᵀ (L unit lower triangular),
/// written out for the fixed size, with one division per pivot: nalgebra's general Cholesky and
/// triangular solves, and divisions in the dependency chain, took most of a plant step
/// (docs/speed.md). Reads the lower triangle only. `None` when a pivot is not positive (A not
/// positive definite, or not finite).
fn solve_spd(a: &Matrix5<f64>, b: &Vec5) -> Option<Vec5> {
    const N: usize = 5;
    let mut l = [[0.0; N]; N];
    // The pivots D and their reciprocals.
    let mut d = [0.0; N];
    let mut inv_d = [0.0; N];
    for j in 0..N {
        // w[p] = L[j][p] d[p], shared by the pivot and the column below it.
        let mut w = [0.0; N];
        let mut pivot = a[(j, j)];
        for p in 0..j {
            w[p] = l[j][p] * d[p];
            pivot -= l[j][p] * w[p];
        }
        if pivot.is_nan() || pivot <= 0.0 {
            return None;
        }
        d[j] = pivot;
        inv_d[j] = 1.0 / pivot;
        for i in j + 1..N {
            let mut v = a[(i, j)];
            for p in 0..j {
                v -= l[i][p] * w[p];
            }
            l[i][j] = v * inv_d[j];
        }
    }
    // L y = b, then Lᵀ x = D⁻¹ y, in place.
    let mut x = *b;
    for i in 0..N {
        for p in 0..i {
            x[i] -= l[i][p] * x[p];
        }
    }
    for i in (0..N).rev() {
        x[i] *= inv_d[i];
        for p in i + 1..N {
            x[i] -= l[p][i] * x[p];
        }
    }
    Some(x)
}

/// One control period: `substeps` classical RK4 steps of dt / substeps with `u` and `env` held.
pub fn integrate_period(
    k: &Constants,
    state: &State,
    u: &Vec5,
    env: &Environment,
    dt: f64,
    substeps: u32,
) -> State {
    let h = dt / f64::from(substeps);
    let mut x = state.to_vector();
    for _ in 0..substeps {
        let k1 = state_derivative(k, &x, u, env);
        let k2 = state_derivative(k, &(x + k1 * (h / 2.0)), u, env);
        let k3 = state_derivative(k, &(x + k2 * (h / 2.0)), u, env);
        let k4 = state_derivative(k, &(x + k3 * h), u, env);
        x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
    }
    State::from_vector(&x)
}

/// The plant core: its state at the current step and the environment it integrates in.
#[derive(Clone, Debug)]
pub struct Plant {
    constants: Constants,
    dt: f64,
    substeps: u32,
    snapshot: PlantSnapshot,
}

/// The plant's state between two steps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlantSnapshot {
    pub state: State,
    pub env: Environment,
    control_link: LinkFaults<Vec5>,
    actuators: ActuatorFaults,
}

/// What one plant step did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantOutput {
    /// The state at t_k+1.
    pub next: State,
    /// The input applied over the step, (u1, u2, τ1, τ2): the controller's, after the control
    /// link and the actuator faults.
    pub applied: [f64; 4],
    /// The [`crate::faults::flags`] of the control link and the actuators in this step.
    pub faults: u32,
}

impl Plant {
    pub fn new(
        constants: Constants,
        dt: f64,
        substeps: u32,
        initial: State,
        env: Environment,
    ) -> Self {
        Plant {
            constants,
            dt,
            substeps,
            snapshot: PlantSnapshot {
                state: initial,
                env,
                control_link: LinkFaults::new(Link::Control),
                actuators: ActuatorFaults::default(),
            },
        }
    }

    /// The state at the current step (before the next [`Core::step`]).
    pub fn state(&self) -> &State {
        &self.snapshot.state
    }

    /// The environment the next period is integrated in.
    pub fn environment(&self) -> &Environment {
        &self.snapshot.env
    }
}

impl Core for Plant {
    /// u_k as the controller sent it, held over [t_k, t_k+1).
    type Input = Vec5;
    type Output = PlantOutput;
    type Snapshot = PlantSnapshot;

    fn step(&mut self, k: u64, u: &Vec5) -> PlantOutput {
        let s = &mut self.snapshot;
        let received = s.control_link.pass(k, *u);
        let applied = s.actuators.actuate(&received);
        let next = integrate_period(
            &self.constants,
            &s.state,
            &applied,
            &s.env,
            self.dt,
            self.substeps,
        );
        s.state = next;
        PlantOutput {
            next,
            applied: [applied[0], applied[1], applied[3], applied[4]],
            faults: s.control_link.flags() | s.actuators.flags(),
        }
    }

    fn apply(&mut self, event: &Event) {
        let s = &mut self.snapshot;
        if let Some((slot, fault)) = event.fault_change() {
            s.control_link.apply(slot, fault);
            s.actuators.apply(slot, fault);
        }
        match *event {
            Event::Terrain(friction) => s.env.friction = friction,
            Event::Disturbance(eps) => s.env.disturbance = eps,
            _ => {}
        }
    }

    fn snapshot(&self) -> PlantSnapshot {
        self.snapshot.clone()
    }

    fn restore(&mut self, snapshot: &PlantSnapshot) {
        self.snapshot = snapshot.clone();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solve_spd_agrees_with_cholesky_and_rejects_indefinite_matrices() {
        let k = Constants::default();
        for (q1, q2) in [(0.0, 0.0), (1.8, 0.8), (-2.5, 1.4), (3.0, -1.5)] {
            let m = mstar(&k, &ArmAngles::new(q1, q2));
            let b = Vec5::new(1.0, -2.0, 3.0, -4.0, 5.0) * 100.0;
            let mine = solve_spd(&m, &b).expect("M* is positive definite");
            let reference = m.cholesky().expect("positive definite").solve(&b);
            assert!((mine - reference).abs().max() <= 1e-12 * reference.abs().max());
            assert!((m * mine - b).abs().max() <= 1e-12 * b.abs().max());
        }
        let mut indefinite = Matrix5::identity();
        indefinite[(3, 3)] = -1.0;
        assert_eq!(solve_spd(&indefinite, &Vec5::zeros()), None);
        assert_eq!(
            solve_spd(&(Matrix5::identity() * f64::NAN), &Vec5::zeros()),
            None
        );
    }
}
