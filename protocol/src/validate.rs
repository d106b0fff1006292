//! Value checks on samples from the network: every number finite (a force also in range). A NaN that entered the
//! controller or the plant would silently poison the run; it is rejected at the door instead.

use skidsim_model::events::Event;

use crate::wire::{AnySample, StateSample};

fn all_finite(values: impl IntoIterator<Item = f64>) -> bool {
    values.into_iter().all(f64::is_finite)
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
        AnySample::Control(c) => {
            all_finite(c.terms.u.iter().copied())
                && all_finite([
                    c.eta3r,
                    c.ahat.a1,
                    c.ahat.a2,
                    c.terms.e_x,
                    c.terms.e_y,
                    c.terms.e_theta,
                ])
                && all_finite(c.measured.to_array())
        }
    };
    if ok {
        Ok(())
    } else {
        Err("non-finite number".into())
    }
}
