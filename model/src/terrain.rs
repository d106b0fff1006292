//! Terrain forces and their regressor (docs/model.md §5): four wheels with a smooth-sign friction,
//! lateral coefficient a1 and longitudinal rolling resistance a2.

use nalgebra::Matrix5x2;
use serde::{Deserialize, Serialize};

use crate::kinematics::body_velocity;
use crate::params::Constants;
use crate::trig::{sin_cos, tanh};
use crate::{Vec5, Vec7};

/// Friction coefficients a = (a1 lateral sliding, a2 longitudinal rolling resistance).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Friction {
    pub a1: f64,
    pub a2: f64,
}

impl Friction {
    pub const fn new(a1: f64, a2: f64) -> Self {
        Friction { a1, a2 }
    }

    pub fn as_vector(&self) -> nalgebra::Vector2<f64> {
        nalgebra::Vector2::new(self.a1, self.a2)
    }
}

/// s(v) = tanh(v / ε_s).
#[inline]
pub fn smooth_sign(v: f64, eps_s: f64) -> f64 {
    tanh(v / eps_s)
}

/// Smooth signs of the contact velocities, which take only four distinct values: the right and
/// left wheels share v_x ∓ ω y_i, the front and rear wheels share v_y + ω x_i.
struct ContactSigns {
    right: f64,
    left: f64,
    front: f64,
    rear: f64,
}

impl ContactSigns {
    fn of(k: &Constants, zeta: &Vec5) -> Self {
        let (v_x, v_y, omega) = body_velocity(k, zeta);
        ContactSigns {
            right: smooth_sign(v_x + omega * k.c, k.eps_s),
            left: smooth_sign(v_x - omega * k.c, k.eps_s),
            front: smooth_sign(v_y + omega * k.a_front, k.eps_s),
            rear: smooth_sign(v_y - omega * k.b_rear, k.eps_s),
        }
    }
}

/// Y_F(ζ), 5×2: F* = Y_F a; column 0 multiplies a1, column 1 multiplies a2.
pub fn friction_regressor(k: &Constants, zeta: &Vec5) -> Matrix5x2<f64> {
    let s = ContactSigns::of(k, zeta);
    let two_n = 2.0 * k.normal_load;
    // Per unit a1: F_by and M_z from the lateral forces; per unit a2: F_bx and M_z from the rolling resistance.
    let f_by1 = two_n * (s.front + s.rear);
    let m_z1 = two_n * (k.a_front * s.front - k.b_rear * s.rear);
    let f_bx2 = two_n * (s.right + s.left);
    let m_z2 = two_n * k.c * (s.right - s.left);
    Matrix5x2::new(
        m_z1 / k.c,
        f_bx2 + m_z2 / k.c,
        -m_z1 / k.c,
        f_bx2 - m_z2 / k.c,
        f_by1,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    )
}

/// The resisting wrench (F_bx, F_by, M_z) in the body frame.
pub fn body_wrench(k: &Constants, zeta: &Vec5, a: &Friction) -> [f64; 3] {
    let s = ContactSigns::of(k, zeta);
    let two_n = 2.0 * k.normal_load;
    let f_bx = a.a2 * two_n * (s.right + s.left);
    let f_by = a.a1 * two_n * (s.front + s.rear);
    let m_z = a.a1 * two_n * (k.a_front * s.front - k.b_rear * s.rear)
        + a.a2 * two_n * k.c * (s.right - s.left);
    [f_bx, f_by, m_z]
}

/// F in generalised coordinates: the body wrench turned into the world frame (7).
pub fn generalised_friction(k: &Constants, theta: f64, zeta: &Vec5, a: &Friction) -> Vec7 {
    let [f_bx, f_by, m_z] = body_wrench(k, zeta, a);
    let (s, c) = sin_cos(theta);
    Vec7::from([
        c * f_bx - s * f_by,
        s * f_bx + c * f_by,
        m_z,
        0.0,
        0.0,
        0.0,
        0.0,
    ])
}

/// Entry-wise bounds Z of |Y_F| over all velocities (every smooth sign at ±1): the Z_ij of the
/// paper's robustness condition k_i > Σ_j Z_ij ã_max,j + E_M (docs/model.md §11).
pub fn regressor_bound(k: &Constants) -> Matrix5x2<f64> {
    let two_n = 2.0 * k.normal_load;
    let lateral_moment = two_n * (k.a_front + k.b_rear) / k.c;
    let longitudinal = 2.0 * two_n;
    Matrix5x2::new(
        lateral_moment,
        longitudinal,
        lateral_moment,
        longitudinal,
        2.0 * two_n,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    )
}
