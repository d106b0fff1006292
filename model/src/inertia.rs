//! Kinetic and potential energy, the inertia matrix, its partial derivatives and the
//! Christoffel Coriolis matrix in generalised coordinates (docs/model.md §2).
//!
//! This is the general (7-coordinate) path, written from T by hand; the plant and the controller
//! use the closed-form reduced matrices of [`crate::reduced`], which tests check against it.

use crate::params::Constants;
use crate::trig::{cos, sin, sin_cos};
use crate::{Mat7, Vec7};

/// Indices into q = (x, y, θ, φ1, φ2, q1, q2).
const X: usize = 0;
const Y: usize = 1;
const THETA: usize = 2;
const PHI1: usize = 3;
const PHI2: usize = 4;
const Q1: usize = 5;
const Q2: usize = 6;

/// The ψ- and q2-dependent entries of M, shared by M and its partial derivatives.
struct ArmCoupling {
    /// M_{x,θ} = M_{x,q1}.
    x_psi: f64,
    /// M_{x,q2}.
    x_q2: f64,
    /// M_{y,θ} = M_{y,q1}.
    y_psi: f64,
    /// M_{y,q2}.
    y_q2: f64,
    /// The yaw inertia of the arm about the platform axis, J1 + (m2 ℓ² + I_r) cos² q2.
    j_psi: f64,
}

/// Fills a symmetric 7×7 matrix from its arm-coupling entries and its diagonal extras.
fn assemble(arm: &ArmCoupling, diag: [f64; 7]) -> Mat7 {
    let mut m = Mat7::from_diagonal(&Vec7::from(diag));
    for (i, j, v) in [
        (X, THETA, arm.x_psi),
        (X, Q1, arm.x_psi),
        (X, Q2, arm.x_q2),
        (Y, THETA, arm.y_psi),
        (Y, Q1, arm.y_psi),
        (Y, Q2, arm.y_q2),
        (THETA, Q1, arm.j_psi),
    ] {
        m[(i, j)] = v;
        m[(j, i)] = v;
    }
    m[(THETA, THETA)] += arm.j_psi;
    m[(Q1, Q1)] += arm.j_psi;
    m
}

/// M(q), 7×7 symmetric positive definite: T = ½ q̇ᵀ M q̇. Depends on θ, q1, q2 only.
pub fn mass_matrix(k: &Constants, q: &Vec7) -> Mat7 {
    let psi = q[THETA] + q[Q1];
    let ((sp, cp), (s2, c2)) = (sin_cos(psi), sin_cos(q[Q2]));
    let ml = k.m2 * k.ell;
    let arm = ArmCoupling {
        x_psi: -ml * c2 * sp,
        x_q2: -ml * s2 * cp,
        y_psi: ml * c2 * cp,
        y_q2: -ml * s2 * sp,
        j_psi: k.j1 + (k.m2 * k.ell * k.ell + k.i_r) * c2 * c2,
    };
    let mut diag = [0.0; 7];
    diag[X] = k.m_b + k.m2;
    diag[Y] = k.m_b + k.m2;
    diag[THETA] = k.i_b;
    diag[PHI1] = 2.0 * k.i_k;
    diag[PHI2] = 2.0 * k.i_k;
    diag[Q2] = k.m2 * k.ell * k.ell + k.i_r;
    assemble(&arm, diag)
}

/// ∂M/∂q_i for i = 0..7 (only θ, q1 and q2 give non-zero matrices).
pub fn mass_matrix_partials(k: &Constants, q: &Vec7) -> [Mat7; 7] {
    let psi = q[THETA] + q[Q1];
    let ((sp, cp), (s2, c2)) = (sin_cos(psi), sin_cos(q[Q2]));
    let ml = k.m2 * k.ell;
    let d_psi = assemble(
        &ArmCoupling {
            x_psi: -ml * c2 * cp,
            x_q2: ml * s2 * sp,
            y_psi: -ml * c2 * sp,
            y_q2: -ml * s2 * cp,
            j_psi: 0.0,
        },
        [0.0; 7],
    );
    let d_q2 = assemble(
        &ArmCoupling {
            x_psi: ml * s2 * sp,
            x_q2: -ml * c2 * cp,
            y_psi: -ml * s2 * cp,
            y_q2: -ml * c2 * sp,
            j_psi: -2.0 * (k.m2 * k.ell * k.ell + k.i_r) * s2 * c2,
        },
        [0.0; 7],
    );
    let mut partials = [Mat7::zeros(); 7];
    partials[THETA] = d_psi;
    partials[Q1] = d_psi;
    partials[Q2] = d_q2;
    partials
}

/// The Christoffel Coriolis matrix C(q, q̇): C_kj = Σ_i ½ (∂M_kj/∂q_i + ∂M_ki/∂q_j − ∂M_ij/∂q_k) q̇_i,
/// so that Ṁ = C + Cᵀ.
pub fn christoffel(k: &Constants, q: &Vec7, qdot: &Vec7) -> Mat7 {
    let dm = mass_matrix_partials(k, q);
    Mat7::from_fn(|row, col| {
        (0..7)
            .map(|i| 0.5 * (dm[i][(row, col)] + dm[col][(row, i)] - dm[row][(i, col)]) * qdot[i])
            .sum()
    })
}

/// D(q) = ∂V/∂q with V = m2 g ℓ sin q2: only the q2 entry is non-zero.
pub fn gravity(k: &Constants, q: &Vec7) -> Vec7 {
    let mut d = Vec7::zeros();
    d[Q2] = k.m2 * k.g * k.ell * cos(q[Q2]);
    d
}

/// T = ½ q̇ᵀ M q̇ [J].
pub fn kinetic_energy(k: &Constants, q: &Vec7, qdot: &Vec7) -> f64 {
    0.5 * qdot.dot(&(mass_matrix(k, q) * qdot))
}

/// V = m2 g ℓ sin q2 [J] (the constant dropped).
pub fn potential_energy(k: &Constants, q: &Vec7) -> f64 {
    k.m2 * k.g * k.ell * sin(q[Q2])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// T written directly from docs/model.md §2, independent of [`mass_matrix`].
    fn kinetic_energy_from_definition(k: &Constants, q: &Vec7, qd: &Vec7) -> f64 {
        let psi = q[THETA] + q[Q1];
        let psid = qd[THETA] + qd[Q1];
        let ell = k.ell;
        let p2dot = [
            qd[X] - ell * sin(q[Q2]) * qd[Q2] * cos(psi) - ell * cos(q[Q2]) * sin(psi) * psid,
            qd[Y] - ell * sin(q[Q2]) * qd[Q2] * sin(psi) + ell * cos(q[Q2]) * cos(psi) * psid,
            ell * cos(q[Q2]) * qd[Q2],
        ];
        let p2sq: f64 = p2dot.iter().map(|v| v * v).sum();
        0.5 * k.m_b * (qd[X] * qd[X] + qd[Y] * qd[Y])
            + 0.5 * k.i_b * qd[THETA] * qd[THETA]
            + k.i_k * (qd[PHI1] * qd[PHI1] + qd[PHI2] * qd[PHI2])
            + 0.5 * k.j1 * psid * psid
            + 0.5 * k.m2 * p2sq
            + 0.5 * k.i_r * (psid * psid * cos(q[Q2]).powi(2) + qd[Q2] * qd[Q2])
    }

    fn sample_state() -> (Vec7, Vec7) {
        (
            Vec7::from([0.3, -1.2, 0.7, 2.0, -1.0, 1.1, 0.4]),
            Vec7::from([0.5, -0.2, 0.3, 1.5, -0.7, 0.8, -0.6]),
        )
    }

    #[test]
    fn mass_matrix_is_the_hessian_of_the_kinetic_energy() {
        let k = Constants::default();
        let (q, _) = sample_state();
        let m = mass_matrix(&k, &q);
        // T is quadratic in q̇, so M_ij = T(e_i + e_j) − T(e_i) − T(e_j) exactly up to rounding.
        let unit = |i: usize| Vec7::from_fn(|r, _| if r == i { 1.0 } else { 0.0 });
        for i in 0..7 {
            for j in 0..7 {
                let t_ij = kinetic_energy_from_definition(&k, &q, &(unit(i) + unit(j)));
                let t_i = kinetic_energy_from_definition(&k, &q, &unit(i));
                let t_j = kinetic_energy_from_definition(&k, &q, &unit(j));
                let expected = if i == j { 2.0 * t_i } else { t_ij - t_i - t_j };
                assert!(
                    (m[(i, j)] - expected).abs() < 1e-12,
                    "M[{i}][{j}] = {} vs {expected}",
                    m[(i, j)]
                );
            }
        }
        assert!(m.cholesky().is_some(), "M must be positive definite");
    }

    #[test]
    fn partials_match_a_central_difference_of_m() {
        let k = Constants::default();
        let (q, _) = sample_state();
        let dm = mass_matrix_partials(&k, &q);
        let h = 1e-6;
        for (i, dm_i) in dm.iter().enumerate() {
            let mut qp = q;
            let mut qm = q;
            qp[i] += h;
            qm[i] -= h;
            let fd = (mass_matrix(&k, &qp) - mass_matrix(&k, &qm)) / (2.0 * h);
            assert!(
                (fd - dm_i).abs().max() < 1e-8,
                "∂M/∂q{i} off by {}",
                (fd - dm_i).abs().max()
            );
        }
    }

    #[test]
    fn mdot_is_c_plus_c_transpose() {
        let k = Constants::default();
        let (q, qd) = sample_state();
        let dm = mass_matrix_partials(&k, &q);
        let mdot = (0..7).fold(Mat7::zeros(), |acc, i| acc + dm[i] * qd[i]);
        let c = christoffel(&k, &q, &qd);
        assert!((mdot - c - c.transpose()).abs().max() < 1e-12);
    }
}
