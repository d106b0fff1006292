//! The cost of one step of each core and of a whole in-process paper run, against the speed goal
//! of ≥ 300 000 steps/s on one core for the 100 000-step paper run.
//!
//! `cargo bench -p skidsim-model -- --warm-up-time 1 --measurement-time 3` keeps it short.

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use skidsim_model::controller::{control_law, ControllerOutput};
use skidsim_model::core::Core;
use skidsim_model::plant::{integrate_period, Environment};
use skidsim_model::runner::InProcessRun;
use skidsim_model::sample::RunDigest;
use skidsim_model::scenario::Scenario;
use skidsim_model::sensor::Sensor;
use skidsim_model::state::State;

fn scenario(name: &str) -> Scenario {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios")
        .join(format!("{name}.toml"));
    skidsim_scenario::load(&path).expect("scenario loads")
}

/// A representative moment of the paper run (moving, on the circle, after the terrain change):
/// the state, the environment and the controller's output there.
fn mid_run(scenario: &Scenario, step: u64) -> (State, Environment, ControllerOutput) {
    let mut run = InProcessRun::new(scenario);
    loop {
        let sample = run.step().expect("run not finished").expect("finite");
        if sample.step == step {
            return (sample.state, sample.env, sample.control);
        }
    }
}

fn steps(c: &mut Criterion) {
    let paper = scenario("paper");
    let k = paper.constants();
    let (state, env, control) = mid_run(&paper, 45_000);
    let reference = paper.trajectory().reference(45_000);

    let mut group = c.benchmark_group("step");
    group.throughput(Throughput::Elements(1));
    group.bench_function("plant (integrate_period, 4 RK4 substeps)", |b| {
        b.iter(|| {
            integrate_period(
                &k,
                black_box(&state),
                black_box(&control.terms.u),
                &env,
                paper.dt,
                paper.substeps,
            )
        })
    });
    group.bench_function("controller (control_law)", |b| {
        b.iter(|| {
            control_law(
                &k,
                &paper.gains,
                black_box(&state),
                black_box(&reference),
                black_box(control.eta3r),
                &control.ahat,
            )
        })
    });
    // The disturbed scenario's sensor draws two Gaussian samples per step.
    let disturbed = scenario("paper-disturbed");
    let mut sensor = Sensor::default();
    for e in disturbed.events.iter().filter(|e| e.step == 0) {
        sensor.apply(&e.event);
    }
    let mut trajectory = paper.trajectory();
    let mut step = 0u64;
    group.bench_function("sensor (noisy) + trajectory", |b| {
        b.iter(|| {
            step = (step + 1) % paper.steps;
            let measured = sensor.step(step, black_box(&state));
            let reference = trajectory.step(black_box(step), &());
            (measured, reference)
        })
    });
    group.finish();

    let mut group = c.benchmark_group("paper run");
    group.sample_size(10);
    group.throughput(Throughput::Elements(paper.steps));
    group.bench_function("in-process", |b| {
        b.iter_batched(
            || InProcessRun::new(&paper),
            |mut run| {
                run.run_to_end(|s| {
                    black_box(s);
                })
                .expect("finite")
            },
            BatchSize::LargeInput,
        )
    });
    group.bench_function("in-process + digest", |b| {
        b.iter_batched(
            || (InProcessRun::new(&paper), RunDigest::new()),
            |(mut run, mut digest)| {
                run.run_to_end(|s| digest.add(s)).expect("finite");
                digest.hex()
            },
            BatchSize::LargeInput,
        )
    });
    group.finish();
}

criterion_group!(benches, steps);
criterion_main!(benches);
