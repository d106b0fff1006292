//! Value checks on samples from the network: every number finite (a force also in range). A NaN that entered the
//! controller or the plant would silently poison the run; it is rejected at the door instead.

use skidsim_model::events::Event;

use crate::wire::{AnySample, StateSample};

fn all_finite(values: impl IntoIterator<Item = f64>) -> bool {
    values.into_iter().all(f64::is_finite)
}

/// Finite, or NaN (absent); never infinite.
fn finite_or_absent(values: impl IntoIterator<Item = f64>) -> bool {
    values.into_iter().all(|v| !v.is_infinite())
}

fn state_sample_finite(s: &StateSample) -> bool {
    all_finite(s.truth.to_array())
        && all_finite(s.measured.to_array())
        && all_finite([s.env.friction.a1, s.env.friction.a2])
        && all_finite(s.env.disturbance)
}

/// Ok if every number in the sample is finite.
pub fn check_sample(sample: &AnySample) -> Result<(), String> {
    let ok = match sample {
        AnySample::State(s) => state_sample_finite(s),
        // The applied input may be NaN only if the controller's was, which is refused.
        AnySample::PlantRecord(r) => state_sample_finite(&r.sample) && all_finite(r.applied),
        AnySample::Reference(r) => all_finite([
            r.x_d,
            r.y_d,
            r.xdot_d,
            r.ydot_d,
            r.xddot_d,
            r.yddot_d,
            r.xdddot_d,
            r.ydddot_d,
            r.theta_d,
            r.v_d,
            r.omega_d,
            r.vdot_d,
            r.omegadot_d,
            r.q_rd[0],
            r.q_rd[1],
            r.qdot_rd[0],
            r.qdot_rd[1],
            r.qddot_rd[0],
            r.qddot_rd[1],
        ]),
        AnySample::Force(f) => return Event::Disturbance(*f).validate(),
        // What the plant applies (u1, u2, τ1, τ2), the tracking errors and the measured state
        // must be finite; u_v, η3r and â may be NaN, which says "absent": a Python component's
        // law that has no such term (docs/components.md).
        AnySample::Control(c) => {
            let u = &c.terms.u;
            all_finite([u[0], u[1], u[3], u[4]])
                && finite_or_absent([u[2], c.eta3r, c.ahat.a1, c.ahat.a2])
                && all_finite([c.terms.e_x, c.terms.e_y, c.terms.e_theta])
                && all_finite(c.terms.e_q)
                && all_finite(c.measured.to_array())
        }
    };
    if ok {
        Ok(())
    } else {
        Err("non-finite number".into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use skidsim_model::controller::{ControlTerms, ControllerOutput};
    use skidsim_model::state::State;
    use skidsim_model::terrain::Friction;
    use skidsim_model::{Vec5, Vec7};

    fn control(edit: impl FnOnce(&mut ControllerOutput)) -> AnySample {
        let mut c = ControllerOutput {
            terms: ControlTerms::default(),
            eta3r: 0.0,
            ahat: Friction::new(0.1, 0.9),
            measured: State {
                q: Vec7::zeros(),
                zeta: Vec5::zeros(),
            },
            faults: 0,
        };
        edit(&mut c);
        AnySample::Control(Box::new(c))
    }

    #[test]
    fn a_control_sample_may_leave_the_terms_the_plant_does_not_apply_absent() {
        assert!(check_sample(&control(|_| {})).is_ok());
        let absent = control(|c| {
            c.terms.u[2] = f64::NAN;
            c.eta3r = f64::NAN;
            c.ahat = Friction::new(f64::NAN, f64::NAN);
        });
        assert!(check_sample(&absent).is_ok());
        for bad in [
            control(|c| c.terms.u[0] = f64::NAN),
            control(|c| c.terms.u[4] = f64::INFINITY),
            control(|c| c.terms.u[2] = f64::INFINITY),
            control(|c| c.eta3r = f64::NEG_INFINITY),
            control(|c| c.terms.e_q[1] = f64::NAN),
        ] {
            assert!(check_sample(&bad).is_err());
        }
    }
}
