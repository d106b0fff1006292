//! Stall detection with recovery (docs/faults.md, "Stalls"): a sample lost in flight while
//! every participant is alive (the test fault `SKIDSIM_TEST_LOSE_SAMPLE`, the plant's state of
//! one step not sent) stalls the run; the time-master notices within its stall timeout, goes
//! back to the last checkpoint, the sample is computed again and the run ends with the
//! unfaulted digest, one stall counted. A sample lost in every epoch stalls the run again at
//! the same step: it fails, naming who waits for what.

mod common;

use std::process::{Command, Stdio};

use tempfile::TempDir;

use common::*;

/// The paper's run shortened to 20 s: checkpoints at 10 s.
const SECONDS: f64 = 20.0;

/// The shortened paper run with the test fault `lose`; its result and the unfaulted digest.
fn run_losing(lose: &str) -> (TempDir, Finished, String) {
    let dir = TempDir::new().unwrap();
    let scenario = shortened("paper.toml", SECONDS, dir.path());
    let reference = in_process_digest(&scenario);
    let out = dir.path().join("out");
    service_binary("time-master");
    let child = Command::new(env!("CARGO_BIN_EXE_skidsim"))
        .arg("run")
        .arg(&scenario)
        .arg("--out")
        .arg(&out)
        .arg("--quiet")
        .env(skidsim_lockstep::lost_sample::VAR, lose)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let done = finish(Guard(child), &out);
    (dir, done, reference)
}

#[test]
fn a_sample_lost_in_flight_is_computed_again_after_a_stall_and_the_digest_is_unchanged() {
    let (_dir, done, reference) = run_losing("state@12000");
    assert!(done.status.success(), "{}", done.stderr);
    assert_eq!(digest(&done), reference);
    assert_eq!(done.summary["network"]["stalls"], 1);
    assert_eq!(done.summary["network"]["restarts"], 0);
}

#[test]
fn a_run_that_stalls_twice_at_one_step_fails_naming_who_waits_for_what() {
    let (_dir, done, _) = run_losing("state@12000/every-epoch");
    assert_eq!(done.status.code(), Some(1), "{}", done.stderr);
    let error = done.summary["error"].as_str().unwrap();
    assert!(
        error.contains("the run stalled twice at step")
            && error.contains("waits for its inputs of step"),
        "{error}"
    );
}
