//! The plant state (q, ζ) ∈ R¹² (docs/model.md §6).

use nalgebra::SVector;
use serde::{Deserialize, Serialize};

use crate::{Vec5, Vec7};

/// The state as one 12-vector, (x, y, θ, φ1, φ2, q1, q2, η1, η2, η3, q̇1, q̇2), for the integrator.
pub type Vec12 = SVector<f64, 12>;

/// Plant state: generalised coordinates q (7) and auxiliary velocities ζ (5).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct State {
    pub q: Vec7,
    pub zeta: Vec5,
}

impl State {
    pub fn from_vector(v: &Vec12) -> Self {
        State {
            q: v.fixed_rows::<7>(0).into_owned(),
            zeta: v.fixed_rows::<5>(7).into_owned(),
        }
    }

    pub fn to_vector(&self) -> Vec12 {
        let mut v = Vec12::zeros();
        v.fixed_rows_mut::<7>(0).copy_from(&self.q);
        v.fixed_rows_mut::<5>(7).copy_from(&self.zeta);
        v
    }

    /// The twelve numbers in the order above.
    pub fn to_array(&self) -> [f64; 12] {
        self.to_vector().into()
    }

    pub fn from_array(a: [f64; 12]) -> Self {
        Self::from_vector(&Vec12::from(a))
    }

    pub fn is_finite(&self) -> bool {
        self.q.iter().chain(self.zeta.iter()).all(|v| v.is_finite())
    }
}
