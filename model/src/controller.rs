//! The controller (docs/model.md §8): Samson's kinematic law for the platform, arm references, and
//! the sliding-mode dynamic law (the paper's (12)) with the virtual force held at zero by
//! integrating the third reference velocity η3r.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::core::Core;
use crate::events::Event;
use crate::faults::{Link, LinkFaults};
use crate::noise::{NoiseChannel, NoiseSlot};
use crate::params::Constants;
use crate::reduced::{bstar_diag, cstar, dstar, mstar, ArmAngles};
use crate::state::State;
use crate::terrain::{friction_regressor, Friction};
use crate::trajectory::Reference;
use crate::trig::sin_cos;
use crate::Vec5;

/// Controller gains (docs/model.md §8).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Gains {
    /// Diagonal of K_d, in the order of ζ.
    pub kd: [f64; 5],
    /// Diagonal of the sliding gain K, in the order of ζ.
    pub k: [f64; 5],
    pub k1: f64,
    pub k2: f64,
    pub kx: f64,
    /// Diagonal of Λ (arm).
    pub lambda: [f64; 2],
}

impl Gains {
    /// The paper's printed gains.
    pub const PAPER: Gains = Gains {
        kd: [500.0; 5],
        k: [10.0; 5],
        k1: 10.0,
        k2: 10.0,
        kx: 1.0,
        lambda: [10.0; 2],
    };
}

/// Where the controller's friction estimates â come from.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum FrictionEstimate {
    /// Fixed estimates, whatever the terrain does.
    Fixed(Friction),
    /// â = a: the controller is told every terrain change (the exact-friction case of §11).
    Exact,
}

/// e = wrap(e) into (−π, π]: π − ((π − e) mod 2π).
pub fn wrap_angle(e: f64) -> f64 {
    use std::f64::consts::PI;
    PI - (PI - e).rem_euclid(2.0 * PI)
}

/// sin(e)/e and its derivative, from s = sin e and c = cos e, with the series below |e| < 1e-4.
fn sinc_and_derivative(e: f64, s: f64, c: f64) -> (f64, f64) {
    if e.abs() < 1e-4 {
        (1.0 - e * e / 6.0, -e / 3.0 + e * e * e / 30.0)
    } else {
        (s / e, (e * c - s) / (e * e))
    }
}

/// Every intermediate quantity of one evaluation of the control law, for the record and the tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ControlTerms {
    pub e_x: f64,
    pub e_y: f64,
    pub e_theta: f64,
    pub de_x: f64,
    pub de_y: f64,
    pub de_theta: f64,
    pub v_r: f64,
    pub omega_r: f64,
    pub vdot_r: f64,
    pub omegadot_r: f64,
    pub e_q: [f64; 2],
    pub qdot_ref: [f64; 2],
    pub qddot_ref: [f64; 2],
    pub zeta_r: Vec5,
    pub zeta_r_dot: Vec5,
    pub e: Vec5,
    pub cstar_zeta_r: Vec5,
    pub yf_ahat: Vec5,
    pub eta3r_dot: f64,
    pub tau_star: Vec5,
    /// u = (B*)⁻¹ τ* = (u1, u2, u_v, τ1, τ2); u_v is zero up to round-off.
    pub u: Vec5,
}

/// sgn with sgn 0 = 0.
fn sgn(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The control law at one step, for the measured state, the reference, η3r and â (docs/model.md §8.1–8.3).
pub fn control_law(
    k: &Constants,
    gains: &Gains,
    measured: &State,
    r: &Reference,
    eta3r: f64,
    ahat: &Friction,
) -> ControlTerms {
    let q = &measured.q;
    let zeta = &measured.zeta;
    let (theta, dx, dy) = (q[2], q[0] - r.x_d, q[1] - r.y_d);
    let (st, ct) = sin_cos(theta);

    // §8.1 kinematic controller.
    let e_x = ct * dx + st * dy;
    let e_y = -st * dx + ct * dy;
    let e_theta = wrap_angle(theta - r.theta_d);
    let v = zeta[0] + zeta[1];
    let omega = (zeta[0] - zeta[1]) / k.c;
    let (se, ce) = sin_cos(e_theta);
    let (sinc, dsinc) = sinc_and_derivative(e_theta, se, ce);
    let v_r = r.v_d * ce - gains.kx * e_x;
    let omega_r = r.omega_d - gains.k1 * e_theta - gains.k2 * r.v_d * sinc * e_y;
    let de_x = omega * e_y + v - r.v_d * ce;
    let de_y = -omega * e_x + r.v_d * se;
    let de_theta = omega - r.omega_d;
    let vdot_r = r.vdot_d * ce - r.v_d * se * de_theta - gains.kx * de_x;
    let omegadot_r = r.omegadot_d
        - gains.k1 * de_theta
        - gains.k2 * (r.vdot_d * sinc * e_y + r.v_d * dsinc * de_theta * e_y + r.v_d * sinc * de_y);

    // §8.2 arm references.
    let mut e_q = [0.0; 2];
    let mut qdot_ref = [0.0; 2];
    let mut qddot_ref = [0.0; 2];
    for i in 0..2 {
        e_q[i] = q[5 + i] - r.q_rd[i];
        qdot_ref[i] = r.qdot_rd[i] - gains.lambda[i] * e_q[i];
        qddot_ref[i] = r.qddot_rd[i] - gains.lambda[i] * (zeta[3 + i] - r.qdot_rd[i]);
    }

    // §8.3 dynamic controller, virtual force held at zero.
    let zeta_r = Vec5::new(
        (v_r + k.c * omega_r) / 2.0,
        (v_r - k.c * omega_r) / 2.0,
        eta3r,
        qdot_ref[0],
        qdot_ref[1],
    );
    let mut zeta_r_dot = Vec5::new(
        (vdot_r + k.c * omegadot_r) / 2.0,
        (vdot_r - k.c * omegadot_r) / 2.0,
        0.0,
        qddot_ref[0],
        qddot_ref[1],
    );
    let e = zeta - zeta_r;
    let arm = ArmAngles::of(q);
    let m = mstar(k, &arm);
    let cstar_zeta_r = cstar(k, &arm, zeta) * zeta_r;
    let yf_ahat = friction_regressor(k, zeta) * Vector2::new(ahat.a1, ahat.a2);
    let d = dstar(k, &arm);
    let feedback = Vec5::from_fn(|i, _| gains.kd[i] * e[i] + gains.k[i] * sgn(e[i]));
    let known = cstar_zeta_r + d + yf_ahat - feedback;
    let coupling: f64 = (0..5)
        .filter(|&j| j != 2)
        .map(|j| m[(2, j)] * zeta_r_dot[j])
        .sum();
    let eta3r_dot = -(coupling + known[2]) / m[(2, 2)];
    zeta_r_dot[2] = eta3r_dot;
    let tau_star = m * zeta_r_dot + known;
    let u = tau_star.component_div(&bstar_diag(k));
    ControlTerms {
        e_x,
        e_y,
        e_theta,
        de_x,
        de_y,
        de_theta,
        v_r,
        omega_r,
        vdot_r,
        omegadot_r,
        e_q,
        qdot_ref,
        qddot_ref,
        zeta_r,
        zeta_r_dot,
        e,
        cstar_zeta_r,
        yf_ahat,
        eta3r_dot,
        tau_star,
        u,
    }
}

/// What the controller reads at step k.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerInput {
    pub measured: State,
    pub reference: Reference,
}

/// The controller's output at step k.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerOutput {
    pub terms: ControlTerms,
    /// η3r(k), the value used in this step.
    pub eta3r: f64,
    /// â used in this step.
    pub ahat: Friction,
    /// The measured state the law used: what the sensor sent, after the state link's faults.
    pub measured: State,
    /// The [`crate::faults::flags`] of the state link in this step.
    pub faults: u32,
}

/// The controller core: its state is η3r, â, the n3 generator and the state link's faults
/// (which act on the state it reads).
#[derive(Clone, Debug)]
pub struct Controller {
    constants: Constants,
    gains: Gains,
    dt: f64,
    estimate: FrictionEstimate,
    snapshot: ControllerSnapshot,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerSnapshot {
    pub eta3r: f64,
    pub ahat: Friction,
    n3: NoiseSlot,
    state_link: LinkFaults<State>,
}

impl Controller {
    /// `initial_friction` is the true terrain at step 0 (used when the estimate is exact);
    /// η3r(0) = η3(0) of the initial state.
    pub fn new(
        constants: Constants,
        gains: Gains,
        dt: f64,
        estimate: FrictionEstimate,
        initial_friction: Friction,
        eta3_0: f64,
    ) -> Self {
        let ahat = match estimate {
            FrictionEstimate::Fixed(a) => a,
            FrictionEstimate::Exact => initial_friction,
        };
        Controller {
            constants,
            gains,
            dt,
            estimate,
            snapshot: ControllerSnapshot {
                eta3r: eta3_0,
                ahat,
                n3: NoiseSlot::default(),
                state_link: LinkFaults::new(Link::State),
            },
        }
    }
}

impl Core for Controller {
    type Input = ControllerInput;
    type Output = ControllerOutput;
    type Snapshot = ControllerSnapshot;

    fn step(&mut self, k: u64, input: &ControllerInput) -> ControllerOutput {
        let s = &mut self.snapshot;
        let measured = s.state_link.pass(k, input.measured);
        let terms = control_law(
            &self.constants,
            &self.gains,
            &measured,
            &input.reference,
            s.eta3r,
            &s.ahat,
        );
        let out = ControllerOutput {
            terms,
            eta3r: s.eta3r,
            ahat: s.ahat,
            measured,
            faults: s.state_link.flags(),
        };
        let n3 = s.n3.draw();
        s.eta3r += self.dt * (terms.eta3r_dot + n3);
        out
    }

    fn apply(&mut self, event: &Event) {
        if let Some((slot, fault)) = event.fault_change() {
            self.snapshot.state_link.apply(slot, fault);
        }
        match *event {
            Event::Terrain(a) if self.estimate == FrictionEstimate::Exact => self.snapshot.ahat = a,
            Event::Noise {
                channel: NoiseChannel::Eta3r,
                spec,
            } => self.snapshot.n3.set(spec),
            _ => {}
        }
    }

    fn snapshot(&self) -> ControllerSnapshot {
        self.snapshot.clone()
    }

    fn restore(&mut self, snapshot: &ControllerSnapshot) {
        self.snapshot = snapshot.clone();
    }
}
