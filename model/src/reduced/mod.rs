//! The reduced equations of motion in ζ (docs/model.md §6): M*, C*, D*, B*.
//!
//! M* and C* come in closed form from `tools/derive_reduced.py` ([`generated`]); they depend on
//! the arm angles only, not on θ. [`mstar_general`] and [`cstar_general`] build the same matrices
//! from the 7-coordinate path of [`crate::inertia`], as the definition to test against.

mod generated;

use nalgebra::Matrix5;

use crate::inertia::{christoffel, mass_matrix};
use crate::kinematics::{dgbar_dtheta, gbar, qdot};
use crate::params::Constants;
use crate::trig::sin_cos;
use crate::{Vec5, Vec7};

/// sin and cos of the arm angles, computed once per evaluation of the reduced dynamics.
#[derive(Clone, Copy, Debug)]
pub struct ArmAngles {
    s1: f64,
    c1: f64,
    s2: f64,
    c2: f64,
}

impl ArmAngles {
    pub fn new(q1: f64, q2: f64) -> Self {
        let ((s1, c1), (s2, c2)) = (sin_cos(q1), sin_cos(q2));
        ArmAngles { s1, c1, s2, c2 }
    }

    /// From the generalised coordinates q.
    pub fn of(q: &Vec7) -> Self {
        Self::new(q[5], q[6])
    }
}

/// M*(q) = Ḡᵀ M Ḡ, 5×5 symmetric positive definite.
pub fn mstar(k: &Constants, arm: &ArmAngles) -> Matrix5<f64> {
    generated::mstar(k, arm.s1, arm.c1, arm.s2, arm.c2)
}

/// C*(q, ζ) = Ḡᵀ (C Ḡ + M Ḡ̇), with C at q̇ = Ḡ ζ.
pub fn cstar(k: &Constants, arm: &ArmAngles, zeta: &Vec5) -> Matrix5<f64> {
    generated::cstar(
        k, arm.s1, arm.c1, arm.s2, arm.c2, zeta[0], zeta[1], zeta[2], zeta[3], zeta[4],
    )
}

/// D* = Ḡᵀ D = (0, 0, 0, 0, m2 g ℓ cos q2).
pub fn dstar(k: &Constants, arm: &ArmAngles) -> Vec5 {
    Vec5::new(0.0, 0.0, 0.0, 0.0, k.m2 * k.g * k.ell * arm.c2)
}

/// The diagonal of B* = Ḡᵀ B̄ = diag(2/r, 2/r, 1, 1, 1) (docs/model.md §4).
pub fn bstar_diag(k: &Constants) -> Vec5 {
    Vec5::new(2.0 / k.r, 2.0 / k.r, 1.0, 1.0, 1.0)
}

/// M* by its definition Ḡᵀ M Ḡ.
pub fn mstar_general(k: &Constants, q: &Vec7) -> Matrix5<f64> {
    let g = gbar(k, q[2]);
    g.transpose() * mass_matrix(k, q) * g
}

/// C* by its definition Ḡᵀ (C Ḡ + M (∂Ḡ/∂θ) θ̇).
pub fn cstar_general(k: &Constants, q: &Vec7, zeta: &Vec5) -> Matrix5<f64> {
    let g = gbar(k, q[2]);
    let qd = qdot(k, q[2], zeta);
    let gdot = dgbar_dtheta(q[2]) * qd[2];
    g.transpose() * (christoffel(k, q, &qd) * g + mass_matrix(k, q) * gdot)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closed_form_equals_the_definition() {
        let k = Constants::default();
        let q = Vec7::from([0.3, -1.2, 0.7, 2.0, -1.0, 1.1, 0.4]);
        let zeta = Vec5::new(0.5, -0.2, 0.3, 0.8, -0.6);
        let arm = ArmAngles::of(&q);
        assert!((mstar(&k, &arm) - mstar_general(&k, &q)).abs().max() < 1e-12);
        assert!(
            (cstar(&k, &arm, &zeta) - cstar_general(&k, &q, &zeta))
                .abs()
                .max()
                < 1e-12
        );
    }
}
