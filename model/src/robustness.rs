//! The sliding-mode robustness condition of the paper's section 5.3 for a scenario
//! (docs/model.md §11.1): on each row i, k_i > Σ_j Z_ij ã_max,j + E_M, with Z the bound of |Y_F|, ã_max the largest
//! friction estimate error over the run's terrains and E_M the largest disturbance.

use serde::Serialize;

use crate::controller::FrictionEstimate;
use crate::events::Event;
use crate::scenario::Scenario;
use crate::terrain::{regressor_bound, Friction};

/// The bound per row of ζ and how the scenario's K compares.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RobustnessReport {
    /// Σ_j Z_ij ã_max,j + E_M, per row of ζ.
    pub bound: [f64; 5],
    /// The scenario's K diagonal.
    pub k: [f64; 5],
    /// ã_max = max over the terrains of |a_j − â_j|.
    pub friction_error_max: [f64; 2],
    /// Rows where K is below the bound.
    pub rows_below: Vec<usize>,
}

impl RobustnessReport {
    pub fn of(scenario: &Scenario) -> Self {
        let terrains = std::iter::once(scenario.initial_friction).chain(
            scenario.events.iter().filter_map(|e| match e.event {
                Event::Terrain(a) => Some(a),
                _ => None,
            }),
        );
        let mut err_max = [0.0f64; 2];
        if let FrictionEstimate::Fixed(ahat) = scenario.estimate {
            for a in terrains {
                let Friction { a1, a2 } = a;
                err_max[0] = err_max[0].max((a1 - ahat.a1).abs());
                err_max[1] = err_max[1].max((a2 - ahat.a2).abs());
            }
        }
        let e_m = scenario
            .events
            .iter()
            .filter_map(|e| match e.event {
                Event::Disturbance(f) => Some(f.iter().fold(0.0f64, |m, v| m.max(v.abs()))),
                _ => None,
            })
            .fold(0.0f64, f64::max);
        let z = regressor_bound(&scenario.constants());
        let bound: [f64; 5] = std::array::from_fn(|i| {
            let platform = if i < 3 { e_m } else { 0.0 };
            z[(i, 0)] * err_max[0] + z[(i, 1)] * err_max[1] + platform
        });
        let k = scenario.gains.k;
        let rows_below = (0..5)
            .filter(|&i| k[i] <= bound[i] && bound[i] > 0.0)
            .collect();
        RobustnessReport {
            bound,
            k,
            friction_error_max: err_max,
            rows_below,
        }
    }

    pub fn is_satisfied(&self) -> bool {
        self.rows_below.is_empty()
    }
}
