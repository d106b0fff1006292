//! Constraints and auxiliary velocities (docs/model.md §3).
//!
//! ζ = (η1, η2, η3, q̇1, q̇2) maps to q̇ = Ḡ(θ) ζ; the columns of G span the null space of the
//! no-longitudinal-slip constraint A(θ) q̇_m = 0.

use nalgebra::{Matrix2x5, SMatrix};

use crate::params::Constants;
use crate::trig::sin_cos;
use crate::{Vec5, Vec7};

/// Ḡ and its derivatives: 7×5.
pub type Mat75 = SMatrix<f64, 7, 5>;
/// G: 5×3.
pub type Mat53 = SMatrix<f64, 5, 3>;

/// A(θ), the 2×5 constraint matrix: rows are the right and the left side (docs/model.md §3).
pub fn constraint_matrix(k: &Constants, theta: f64) -> Matrix2x5<f64> {
    let (s, c) = sin_cos(theta);
    Matrix2x5::new(c, s, k.c, -k.r, 0.0, c, s, -k.c, 0.0, -k.r)
}

/// G(θ), 5×3: q̇_m = G η (docs/model.md §3).
pub fn g_matrix(k: &Constants, theta: f64) -> Mat53 {
    let (s, c) = sin_cos(theta);
    let mut g = Mat53::zeros();
    g.set_column(0, &nalgebra::Vector5::new(c, s, 1.0 / k.c, 2.0 / k.r, 0.0));
    g.set_column(1, &nalgebra::Vector5::new(c, s, -1.0 / k.c, 0.0, 2.0 / k.r));
    g.set_column(2, &nalgebra::Vector5::new(-s, c, 0.0, 0.0, 0.0));
    g
}

/// Ḡ(θ) = blockdiag(G, I₂), 7×5: q̇ = Ḡ ζ.
pub fn gbar(k: &Constants, theta: f64) -> Mat75 {
    let mut gb = Mat75::zeros();
    gb.fixed_view_mut::<5, 3>(0, 0)
        .copy_from(&g_matrix(k, theta));
    gb[(5, 3)] = 1.0;
    gb[(6, 4)] = 1.0;
    gb
}

/// ∂Ḡ/∂θ, 7×5; along a motion Ḡ̇ = (∂Ḡ/∂θ) θ̇.
pub fn dgbar_dtheta(theta: f64) -> Mat75 {
    let (s, c) = sin_cos(theta);
    let mut d = Mat75::zeros();
    d[(0, 0)] = -s;
    d[(0, 1)] = -s;
    d[(0, 2)] = -c;
    d[(1, 0)] = c;
    d[(1, 1)] = c;
    d[(1, 2)] = -s;
    d
}

/// q̇ = Ḡ(θ) ζ without forming Ḡ (the plant's hot path).
pub fn qdot(k: &Constants, theta: f64, zeta: &Vec5) -> Vec7 {
    let (s, c) = sin_cos(theta);
    let v_x = zeta[0] + zeta[1];
    let v_y = zeta[2];
    Vec7::from([
        c * v_x - s * v_y,
        s * v_x + c * v_y,
        (zeta[0] - zeta[1]) / k.c,
        2.0 * zeta[0] / k.r,
        2.0 * zeta[1] / k.r,
        zeta[3],
        zeta[4],
    ])
}

/// Body-frame platform velocity (v_x, v_y, ω) from ζ.
pub fn body_velocity(k: &Constants, zeta: &Vec5) -> (f64, f64, f64) {
    (zeta[0] + zeta[1], zeta[2], (zeta[0] - zeta[1]) / k.c)
}
