//! The model, trajectory, controller, plant step and first closed-loop steps against the
//! reference values of `model/tests/vectors/*.json` (values of an independent implementation of
//! docs/model.md, each file stating its keys and the tolerance it is met to; see
//! `model/tests/vectors/README.md`), each to the tolerance its file states.
//!
//! `$SKIDSIM_VECTORS` names another folder of vectors in the same format.

use std::path::PathBuf;

use serde_json::Value;
use skidsim_model::controller::{
    control_law, wrap_angle, Controller, ControllerInput, FrictionEstimate, Gains,
};
use skidsim_model::core::Core;
use skidsim_model::inertia::{
    christoffel, gravity, kinetic_energy, mass_matrix, mass_matrix_partials,
};
use skidsim_model::kinematics::{constraint_matrix, dgbar_dtheta, g_matrix, gbar, qdot};
use skidsim_model::params::Constants;
use skidsim_model::plant::{integrate_period, state_derivative, Environment, Plant};
use skidsim_model::reduced::{bstar_diag, cstar, dstar, mstar, ArmAngles};
use skidsim_model::scenario::Scenario;
use skidsim_model::state::{State, Vec12};
use skidsim_model::terrain::{body_wrench, friction_regressor, generalised_friction, Friction};
use skidsim_model::trajectory::Reference;
use skidsim_model::{Vec5, Vec7};

fn vectors_dir() -> PathBuf {
    std::env::var_os("SKIDSIM_VECTORS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/vectors"))
}

fn load(name: &str) -> Value {
    let path = vectors_dir().join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "cannot read {} ({e}); set SKIDSIM_VECTORS to the vectors folder",
            path.display()
        )
    });
    serde_json::from_str(&text).expect("vector file is JSON")
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn list(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not a list: {v}"))
        .iter()
        .map(num)
        .collect()
}

fn rows(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .expect("matrix is a list of rows")
        .iter()
        .map(list)
        .collect()
}

/// Compares numbers with |mine − given| ≤ tol · max(1, |given|).
struct Check {
    tol: f64,
    compared: usize,
}

impl Check {
    fn new(tol: f64) -> Self {
        Check { tol, compared: 0 }
    }

    fn scalar(&mut self, what: &str, mine: f64, given: f64) {
        let bound = self.tol * given.abs().max(1.0);
        assert!(
            (mine - given).abs() <= bound,
            "{what}: mine {mine:e}, given {given:e}, |diff| {:e} > {bound:e}",
            (mine - given).abs()
        );
        self.compared += 1;
    }

    fn vector(&mut self, what: &str, mine: &[f64], given: &Value) {
        let given = list(given);
        assert_eq!(mine.len(), given.len(), "{what}: length");
        for (i, (m, g)) in mine.iter().zip(&given).enumerate() {
            self.scalar(&format!("{what}[{i}]"), *m, *g);
        }
    }

    fn matrix<R: nalgebra::Dim, C: nalgebra::Dim, S: nalgebra::RawStorage<f64, R, C>>(
        &mut self,
        what: &str,
        mine: &nalgebra::Matrix<f64, R, C, S>,
        given: &Value,
    ) {
        let given = rows(given);
        assert_eq!(
            (mine.nrows(), mine.ncols()),
            (given.len(), given[0].len()),
            "{what}: shape"
        );
        for (i, row) in given.iter().enumerate() {
            for (j, g) in row.iter().enumerate() {
                self.scalar(&format!("{what}[{i}][{j}]"), mine[(i, j)], *g);
            }
        }
    }

    fn angle(&mut self, what: &str, mine: f64, given: f64) {
        self.scalar(what, given + wrap_angle(mine - given), given);
    }
}

fn vec7(v: &Value) -> Vec7 {
    Vec7::from_column_slice(&list(v))
}

fn vec5(v: &Value) -> Vec5 {
    Vec5::from_column_slice(&list(v))
}

fn state(v: &Value) -> State {
    State::from_vector(&Vec12::from_column_slice(&list(v)))
}

fn friction(v: &Value) -> Friction {
    let a = list(v);
    Friction::new(a[0], a[1])
}

fn pair(v: &Value) -> [f64; 2] {
    let a = list(v);
    [a[0], a[1]]
}

fn reference(v: &Value) -> Reference {
    Reference {
        segment: v["segment"].as_u64().unwrap_or(0) as u32,
        x_d: num(&v["x_d"]),
        y_d: num(&v["y_d"]),
        xdot_d: num(&v["xdot_d"]),
        ydot_d: num(&v["ydot_d"]),
        xddot_d: num(&v["xddot_d"]),
        yddot_d: num(&v["yddot_d"]),
        xdddot_d: num(&v["xdddot_d"]),
        ydddot_d: num(&v["ydddot_d"]),
        theta_d: num(&v["theta_d"]),
        v_d: num(&v["v_d"]),
        omega_d: num(&v["omega_d"]),
        vdot_d: num(&v["vdot_d"]),
        omegadot_d: num(&v["omegadot_d"]),
        q_rd: pair(&v["q_rd"]),
        qdot_rd: pair(&v["qdot_rd"]),
        qddot_rd: pair(&v["qddot_rd"]),
    }
}

/// The tolerance a file states in its `description.tolerance` text: the number is written here
/// once per file, and checked to stand in that text so the two cannot drift apart.
fn stated_tolerance(file: &Value, tol: f64, written: &str) -> f64 {
    let text = file["description"]["tolerance"]
        .as_str()
        .expect("file states its tolerance");
    assert!(
        text.contains(written),
        "the file's tolerance is no longer {written}: {text}"
    );
    tol
}

fn paper_scenario() -> Scenario {
    skidsim_scenario::load(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml"),
    )
    .expect("paper scenario")
}

#[test]
fn parameters_match() {
    let file = load("model.json");
    let k = Constants::default();
    let p = &file["params"];
    let mut c = Check::new(1e-15);
    for (name, mine) in [
        ("r", k.r),
        ("c", k.c),
        ("a_front", k.a_front),
        ("b_rear", k.b_rear),
        ("m2", k.m2),
        ("J1", k.j1),
        ("g", k.g),
        ("ell", k.ell),
        ("m_b", k.m_b),
        ("I_b", k.i_b),
        ("I_r", k.i_r),
        ("m_tot", k.m_tot),
        ("N_i", k.normal_load),
        ("eps_s", k.eps_s),
    ] {
        c.scalar(name, mine, num(&p[name]["value"]));
    }
}

#[test]
fn model_quantities_match() {
    let file = load("model.json");
    let tol = stated_tolerance(&file, 1e-12, "1e-12 * max(1, |given|)");
    let k = Constants::default();
    let mut c = Check::new(tol);
    for case in file["cases"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let q = vec7(&case["q"]);
        let zeta = vec5(&case["zeta"]);
        let a = friction(&case["a"]);
        let arm = ArmAngles::of(&q);
        let qd = qdot(&k, q[2], &zeta);
        c.vector(&format!("{name}.qdot"), qd.as_slice(), &case["qdot"]);
        c.matrix(&format!("{name}.M"), &mass_matrix(&k, &q), &case["M"]);
        for (i, dm) in mass_matrix_partials(&k, &q).iter().enumerate() {
            c.matrix(&format!("{name}.dM_dq[{i}]"), dm, &case["dM_dq"][i]);
        }
        c.matrix(&format!("{name}.C"), &christoffel(&k, &q, &qd), &case["C"]);
        c.vector(&format!("{name}.D"), gravity(&k, &q).as_slice(), &case["D"]);
        c.matrix(
            &format!("{name}.A"),
            &constraint_matrix(&k, q[2]),
            &case["A"],
        );
        c.matrix(&format!("{name}.G"), &g_matrix(&k, q[2]), &case["G"]);
        c.matrix(&format!("{name}.Gbar"), &gbar(&k, q[2]), &case["Gbar"]);
        c.matrix(
            &format!("{name}.dGbar_dtheta"),
            &dgbar_dtheta(q[2]),
            &case["dGbar_dtheta"],
        );
        c.matrix(&format!("{name}.Mstar"), &mstar(&k, &arm), &case["Mstar"]);
        c.matrix(
            &format!("{name}.Cstar"),
            &cstar(&k, &arm, &zeta),
            &case["Cstar"],
        );
        c.vector(
            &format!("{name}.Dstar"),
            dstar(&k, &arm).as_slice(),
            &case["Dstar"],
        );
        c.vector(
            &format!("{name}.Bstar_diag"),
            bstar_diag(&k).as_slice(),
            &case["Bstar_diag"],
        );
        let yf = friction_regressor(&k, &zeta);
        c.matrix(&format!("{name}.YF"), &yf, &case["YF"]);
        c.vector(
            &format!("{name}.Fstar"),
            (yf * a.as_vector()).as_slice(),
            &case["Fstar"],
        );
        c.vector(
            &format!("{name}.body_wrench"),
            &body_wrench(&k, &zeta, &a),
            &case["body_wrench"],
        );
        c.vector(
            &format!("{name}.F"),
            generalised_friction(&k, q[2], &zeta, &a).as_slice(),
            &case["F"],
        );
        c.scalar(
            &format!("{name}.kinetic_energy"),
            kinetic_energy(&k, &q, &qd),
            num(&case["kinetic_energy"]),
        );
    }
    assert!(c.compared > 1000, "compared only {} numbers", c.compared);
}

#[test]
fn trajectory_samples_match() {
    let file = load("trajectory.json");
    let tol = stated_tolerance(&file, 1e-12, "1e-12 * max(1, |given|)");
    let traj = paper_scenario().trajectory();
    let mut c = Check::new(tol);
    let cases = file["cases"].as_array().unwrap();
    for case in cases {
        let k = case["k"].as_u64().unwrap();
        let r = traj.reference(k);
        let given = reference(case);
        assert_eq!(r.segment, given.segment, "segment at k = {k}");
        c.scalar(&format!("k={k}.t"), k as f64 * 0.001, num(&case["t"]));
        for (what, mine, g) in [
            ("x_d", r.x_d, given.x_d),
            ("y_d", r.y_d, given.y_d),
            ("xdot_d", r.xdot_d, given.xdot_d),
            ("ydot_d", r.ydot_d, given.ydot_d),
            ("xddot_d", r.xddot_d, given.xddot_d),
            ("yddot_d", r.yddot_d, given.yddot_d),
            ("xdddot_d", r.xdddot_d, given.xdddot_d),
            ("ydddot_d", r.ydddot_d, given.ydddot_d),
            ("v_d", r.v_d, given.v_d),
            ("omega_d", r.omega_d, given.omega_d),
            ("vdot_d", r.vdot_d, given.vdot_d),
            ("omegadot_d", r.omegadot_d, given.omegadot_d),
        ] {
            c.scalar(&format!("k={k}.{what}"), mine, g);
        }
        c.angle(&format!("k={k}.theta_d"), r.theta_d, given.theta_d);
        c.vector(&format!("k={k}.q_rd"), &r.q_rd, &case["q_rd"]);
        c.vector(&format!("k={k}.qdot_rd"), &r.qdot_rd, &case["qdot_rd"]);
        c.vector(&format!("k={k}.qddot_rd"), &r.qddot_rd, &case["qddot_rd"]);
    }
    c.vector(
        "p_d2_at_61_5",
        &[traj.reference(61_500).x_d, traj.reference(61_500).y_d],
        &file["description"]["p_d2_at_61_5"],
    );
    assert_eq!(cases.len(), 15);
}

fn gains_of(g: &Value) -> (Gains, Friction) {
    let arr5 = |v: &Value| -> [f64; 5] { list(v).try_into().unwrap() };
    let gains = Gains {
        kd: arr5(&g["Kd_diag"]),
        k: arr5(&g["K_diag"]),
        k1: num(&g["k1"]),
        k2: num(&g["k2"]),
        kx: num(&g["kx"]),
        lambda: pair(&g["Lambda_diag"]),
    };
    assert_eq!(num(&g["eps_s"]), Constants::default().eps_s);
    (gains, friction(&g["ahat"]))
}

#[test]
fn controller_outputs_match() {
    let file = load("controller.json");
    let tol = stated_tolerance(&file, 1e-10, "1e-10 * max(1, |given|)");
    let k = Constants::default();
    let mut c = Check::new(tol);
    for case in file["cases"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let (gains, ahat) = gains_of(&case["gains"]);
        let measured = state(&case["measured_state"]);
        let r = reference(&case["reference"]);
        let t = control_law(&k, &gains, &measured, &r, num(&case["eta3r"]), &ahat);
        let out = &case["out"];
        for (what, mine) in [
            ("e_x", t.e_x),
            ("e_y", t.e_y),
            ("de_x", t.de_x),
            ("de_y", t.de_y),
            ("de_theta", t.de_theta),
            ("v_r", t.v_r),
            ("omega_r", t.omega_r),
            ("vdot_r", t.vdot_r),
            ("omegadot_r", t.omegadot_r),
            ("eta1r", t.zeta_r[0]),
            ("eta2r", t.zeta_r[1]),
            ("eta1r_dot", t.zeta_r_dot[0]),
            ("eta2r_dot", t.zeta_r_dot[1]),
            ("eta3r_dot", t.eta3r_dot),
        ] {
            c.scalar(&format!("{name}.{what}"), mine, num(&out[what]));
        }
        c.angle(&format!("{name}.e_theta"), t.e_theta, num(&out["e_theta"]));
        c.vector(&format!("{name}.e_q"), &t.e_q, &out["e_q"]);
        c.vector(&format!("{name}.qdot_ref"), &t.qdot_ref, &out["qdot_ref"]);
        c.vector(
            &format!("{name}.qddot_ref"),
            &t.qddot_ref,
            &out["qddot_ref"],
        );
        c.vector(
            &format!("{name}.zeta_r"),
            t.zeta_r.as_slice(),
            &out["zeta_r"],
        );
        c.vector(
            &format!("{name}.zeta_r_dot"),
            t.zeta_r_dot.as_slice(),
            &out["zeta_r_dot"],
        );
        c.vector(&format!("{name}.e"), t.e.as_slice(), &out["e"]);
        c.vector(
            &format!("{name}.Cstar_zeta_r"),
            t.cstar_zeta_r.as_slice(),
            &out["Cstar_zeta_r"],
        );
        c.vector(
            &format!("{name}.YF_ahat"),
            t.yf_ahat.as_slice(),
            &out["YF_ahat"],
        );
        c.vector(
            &format!("{name}.tau_star"),
            t.tau_star.as_slice(),
            &out["tau_star"],
        );
        c.vector(&format!("{name}.u"), t.u.as_slice(), &out["u"]);
        assert!(t.u[2].abs() <= 1e-9, "{name}: u_v = {:e}", t.u[2]);
    }
    assert!(c.compared > 200);
}

#[test]
fn plant_steps_match() {
    let file = load("plant_step.json");
    let tol = stated_tolerance(&file, 1e-12, "1e-12 * max(1, |given|)");
    let k = Constants::default();
    let mut c = Check::new(tol);
    for case in file["cases"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        assert_eq!(num(&case["eps_s"]), k.eps_s);
        let s = state(&case["state_in"]);
        let u = vec5(&case["u"]);
        let env = Environment {
            friction: friction(&case["a"]),
            disturbance: [0.0; 3],
        };
        let rhs = state_derivative(&k, &s.to_vector(), &u, &env);
        c.vector(
            &format!("{name}.rhs"),
            rhs.as_slice(),
            &case["rhs_at_state_in"],
        );
        let n_sub = case["N_sub"].as_u64().unwrap() as u32;
        let out = integrate_period(&k, &s, &u, &env, num(&case["dt"]), n_sub);
        c.vector(
            &format!("{name}.state_out"),
            &out.to_array(),
            &case["state_out"],
        );
    }
}

/// The free-running test: the real cores from the initial state, never reset.
#[test]
fn first_closed_loop_steps_match() {
    let file = load("closed_loop_first_steps.json");
    let tol = stated_tolerance(&file, 1e-9, "1e-9 * max(1, |given|)");
    let scenario = paper_scenario();
    let k = scenario.constants();
    let env = Environment {
        friction: scenario.initial_friction,
        disturbance: [0.0; 3],
    };
    let mut plant = Plant::new(k, scenario.dt, scenario.substeps, scenario.initial, env);
    let FrictionEstimate::Fixed(_) = scenario.estimate else {
        panic!("paper scenario has fixed estimates")
    };
    let mut controller = Controller::new(
        k,
        scenario.gains,
        scenario.dt,
        scenario.estimate,
        scenario.initial_friction,
        0.0,
    );
    assert_eq!(scenario.gains, Gains::PAPER);
    let traj = scenario.trajectory();
    let mut c = Check::new(tol);
    let steps = file["steps"].as_array().unwrap();
    for entry in steps {
        let step = entry["k"].as_u64().unwrap();
        let s = *plant.state();
        c.vector(&format!("k={step}.state"), &s.to_array(), &entry["state"]);
        let out = controller.step(
            step,
            &ControllerInput {
                measured: s,
                reference: traj.reference(step),
            },
        );
        let t = &out.terms;
        c.scalar(&format!("k={step}.eta3r"), out.eta3r, num(&entry["eta3r"]));
        c.vector(
            &format!("k={step}.a"),
            &[
                plant.environment().friction.a1,
                plant.environment().friction.a2,
            ],
            &entry["a"],
        );
        c.scalar(&format!("k={step}.e_x"), t.e_x, num(&entry["e_x"]));
        c.scalar(&format!("k={step}.e_y"), t.e_y, num(&entry["e_y"]));
        c.angle(
            &format!("k={step}.e_theta"),
            t.e_theta,
            num(&entry["e_theta"]),
        );
        c.vector(&format!("k={step}.e_q"), &t.e_q, &entry["e_q"]);
        c.vector(
            &format!("k={step}.zeta_r"),
            t.zeta_r.as_slice(),
            &entry["zeta_r"],
        );
        c.vector(&format!("k={step}.e"), t.e.as_slice(), &entry["e"]);
        c.scalar(
            &format!("k={step}.eta3r_dot"),
            t.eta3r_dot,
            num(&entry["eta3r_dot"]),
        );
        c.vector(
            &format!("k={step}.tau_star"),
            t.tau_star.as_slice(),
            &entry["tau_star"],
        );
        c.vector(&format!("k={step}.u"), t.u.as_slice(), &entry["u"]);
        let next = plant.step(step, &t.u).next;
        c.vector(
            &format!("k={step}.state_next"),
            &next.to_array(),
            &entry["state_next"],
        );
        c.scalar(
            &format!("k={step}.eta3r_next"),
            controller.snapshot().eta3r,
            num(&entry["eta3r_next"]),
        );
    }
    assert_eq!(steps.len(), 50);
}
