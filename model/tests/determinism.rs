//! Reproducibility (docs/model.md §9): a scenario gives the same digest on every run, and a
//! run snapshotted between two steps, carried through JSON and restored into fresh cores,
//! finishes with the same digest, for the noiseless and the noisy paper runs (the noise
//! generators' states travel in the snapshot).

mod common;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skidsim_model::runner::{InProcessRun, RunSnapshot};
use skidsim_model::sample::RunDigest;
use skidsim_model::scenario::Scenario;

/// The digest of a whole run, and, for each of `at` (ascending), the snapshot taken and the
/// digest so far when step `at` is next.
fn run(scenario: &Scenario, at: &[u64]) -> (String, Vec<(RunSnapshot, RunDigest)>) {
    let mut run = InProcessRun::new(scenario);
    let mut digest = RunDigest::new();
    let mut taken = Vec::new();
    while let Some(sample) = run.step() {
        digest.add(&sample.expect("finite"));
        if at.contains(&run.next_step()) {
            taken.push((run.snapshot(), digest.clone()));
        }
    }
    assert_eq!(digest.samples(), scenario.steps);
    (digest.hex(), taken)
}

/// Restores `snapshot` into a fresh run, after a round trip through JSON, and finishes it.
fn finish_from(scenario: &Scenario, snapshot: &RunSnapshot, mut digest: RunDigest) -> String {
    let json = serde_json::to_string(snapshot).expect("snapshot serialises");
    let back: RunSnapshot = serde_json::from_str(&json).expect("snapshot deserialises");
    assert_eq!(&back, snapshot, "the JSON round trip changed the snapshot");
    let mut run = InProcessRun::new(scenario);
    run.restore(&back);
    assert_eq!(run.next_step(), snapshot.next_step);
    run.run_to_end(|s| digest.add(s)).expect("finite");
    digest.hex()
}

fn check(name: &str) {
    let scenario = common::scenario(name);
    // Seeded random steps, and the steps where the terrain changes and the path switches (an
    // event applies at the start of its step, so a snapshot just before it must carry it).
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut at: Vec<u64> = (0..3)
        .map(|_| rng.random_range(1..scenario.steps))
        .collect();
    at.extend([30_000, 40_000, 61_500]);
    at.sort_unstable();
    let (first, taken) = run(&scenario, &at);
    assert_eq!(taken.len(), at.len());
    let (second, _) = run(&scenario, &[]);
    assert_eq!(first, second, "{name}: two runs, two digests");
    for (snapshot, digest) in &taken {
        let resumed = finish_from(&scenario, snapshot, digest.clone());
        assert_eq!(
            resumed, first,
            "{name}: resumed at step {} gives another digest",
            snapshot.next_step
        );
    }
}

#[test]
fn paper_is_reproducible_and_resumable() {
    check("paper");
}

#[test]
fn noisy_paper_is_reproducible_and_resumable() {
    check("paper-disturbed");
}

/// The noise reaches the samples: the first second of the two paper runs differs, so the
/// checks above do not compare runs that ignore their noise generators.
#[test]
fn the_noise_changes_the_digest() {
    let first_second = |name: &str| {
        let mut run = InProcessRun::new(&common::scenario(name));
        let mut digest = RunDigest::new();
        for _ in 0..1000 {
            digest.add(&run.step().expect("steps left").expect("finite"));
        }
        digest.hex()
    };
    assert_ne!(first_second("paper"), first_second("paper-disturbed"));
}
