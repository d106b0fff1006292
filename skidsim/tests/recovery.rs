//! Recovery from real faults of the co-simulation: a service killed (SIGKILL) or hung (SIGSTOP)
//! at a random time is restarted, every participant goes back to the last checkpoint, and the
//! run ends with the digest of the run without the fault; a killed time-master ends the run
//! with every sample on disk, and `skidsim resume` completes it to the same digest.
//!
//! The fault times are random (from the clock) and printed, so a failure can be replayed with
//! the same `--kill SERVICE@T`.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};

use serde_json::Value;

use tempfile::TempDir;

use common::*;

/// The paper's run shortened to 30 s: checkpoints at 0, 10 and 20 s.
const SECONDS: f64 = 30.0;
/// Faults fall where the service still has steps to compute (one that has finished them has
/// nothing to recover). A fault falls once the recorder has recorded its time, and every service
/// may run up to the time-master's window (4 096 steps, 4.096 s) ahead of the recorder: the
/// trajectory always does, and the plant and the controller can too when the recorder's CPU is
/// the busier one. (One run of the two-fault test below, under the parallel tests, had a restart
/// count other than two, with the hang allowed until 29 s; its output was not kept.)
const LAST_KILL: f64 = SECONDS - 4.096 - 1.0;

/// A time in [lo, hi), different at every call.
fn random_time(lo: f64, hi: f64) -> f64 {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    let x = (nanos as u64).wrapping_mul(6364136223846793005) >> 11;
    let t = lo + (hi - lo) * (x as f64 / (1u64 << 53) as f64);
    (t * 1000.0).round() / 1000.0
}

fn rows(out: &Path) -> u64 {
    std::fs::read_to_string(out.join("samples.csv"))
        .unwrap()
        .lines()
        .count() as u64
        - 1
}

/// The shortened paper scenario in a folder of its own (kept while the first item lives), its
/// in-process digest, and where its run's output goes.
fn shortened_run() -> (TempDir, PathBuf, String, PathBuf) {
    let dir = TempDir::new().unwrap();
    let scenario = shortened("paper.toml", SECONDS, dir.path());
    let reference = in_process_digest(&scenario);
    let out = dir.path().join("out");
    (dir, scenario, reference, out)
}

/// Runs the shortened paper scenario with `flags`, and checks it ends with the unfaulted
/// digest, every row in samples.csv, and `restarts` restarts reported.
fn recovers(flags: &[&str], restarts: u64) {
    let (_dir, scenario, reference, _) = shortened_run();
    eprintln!("faults: {flags:?}");
    let (done, out) = run_distributed(&scenario, flags);
    assert_eq!(digest(&done), reference, "{}", done.stderr);
    assert_eq!(
        done.summary["network"]["restarts"], restarts,
        "{}",
        done.stderr
    );
    assert!(done.stderr.contains("restarting"), "{}", done.stderr);
    assert_eq!(rows(&out.path().join("out")), 30_000);
}

#[test]
fn a_plant_killed_at_a_random_time_is_replaced_and_the_digest_is_unchanged() {
    let at = format!("plant-service@{}", random_time(0.0, LAST_KILL));
    recovers(&["--kill", &at], 1);
}

#[test]
fn a_controller_killed_at_a_random_time_is_replaced_and_the_digest_is_unchanged() {
    let at = format!("controller-service@{}", random_time(0.0, LAST_KILL));
    recovers(&["--kill", &at], 1);
}

#[test]
fn a_trajectory_killed_at_a_random_time_is_replaced_and_the_digest_is_unchanged() {
    let at = format!("trajectory-service@{}", random_time(0.0, LAST_KILL));
    recovers(&["--kill", &at], 1);
}

#[test]
fn two_faults_in_one_run_are_both_recovered() {
    let first = random_time(0.0, SECONDS / 2.0);
    let plant = format!("plant-service@{first}");
    let controller = format!("controller-service@{}", random_time(first + 1.0, LAST_KILL));
    recovers(&["--kill", &plant, "--hang", &controller], 2);
}

/// A SIGSTOP from outside (not from skidsim's own fault flags): the time-master's heartbeat
/// timeout finds the hung service, skidsim kills it and starts another, and the run recovers.
#[test]
fn an_externally_hung_service_is_detected_by_its_heartbeat_and_recovered() {
    let (_dir, scenario, reference, out) = shortened_run();
    let run_id = format!("hung-{}", std::process::id());
    let mut run = start_run(&scenario, &out, &["--run-id", &run_id]);
    wait_for_samples(&mut run, &out);
    let pid = pid_of("controller-service", &run_id).expect("the controller is running");
    // SAFETY: sends a signal to a child process of this test's run.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGSTOP) }, 0);
    let done = finish(run, &out);
    assert!(done.status.success(), "{}", done.stderr);
    assert!(
        done.stderr
            .contains("controller-service hung: no heartbeat"),
        "{}",
        done.stderr
    );
    assert_eq!(digest(&done), reference);
    assert_eq!(done.summary["network"]["restarts"], 1);
}

/// A service killed after its steps were done loses nothing: the trajectory, which runs up to
/// 4.096 s ahead, has finished at 29.9 s of the 30 s run, so the time-master does not count it
/// as lost, and the run completes with the unfaulted digest and a warning naming it. (Were it
/// killed before it finished, under a very slow machine, it would be restarted instead.)
#[test]
fn a_service_killed_after_its_steps_were_done_is_a_warning_not_a_failure() {
    let (_dir, scenario, reference, out) = shortened_run();
    let done = finish(
        start_run(&scenario, &out, &["--kill", "trajectory-service@29.9"]),
        &out,
    );
    assert!(done.status.success(), "{}", done.stderr);
    assert_eq!(digest(&done), reference, "{}", done.stderr);
    assert_eq!(rows(&out), 30_000);
    let late_exits = done.summary["network"]["late_exits"].as_array().unwrap();
    if done.summary["network"]["restarts"] == 0 {
        assert_eq!(late_exits.len(), 1, "{late_exits:?}");
        let warning = late_exits[0].as_str().unwrap();
        assert!(
            warning.starts_with("after its steps were done")
                && warning.contains("trajectory-service exited with signal: 9"),
            "{warning}"
        );
        assert!(
            done.stderr.contains(&format!("warning: {warning}")),
            "{}",
            done.stderr
        );
    } else {
        eprintln!("the trajectory had not finished at 29.9 s: it was recovered instead");
        assert_eq!(done.summary["network"]["restarts"], 1, "{}", done.stderr);
    }
}

/// Runs the shortened paper scenario with `flags` and kills its time-master at a random time,
/// which cannot be replaced: checks the run ends with a clear report and every sample on disk.
/// Returns the folder it lives in, the unfaulted digest, the output folder and the summary.
fn run_whose_time_master_is_killed(flags: &[&str]) -> (TempDir, String, PathBuf, Value) {
    let (dir, scenario, reference, out) = shortened_run();
    let at = random_time(10.5, SECONDS - 1.0);
    eprintln!("time-master killed at {at} s");
    let kill = format!("time-master@{at}");
    let mut args = vec!["--kill", kill.as_str()];
    args.extend_from_slice(flags);
    let done = finish(start_run(&scenario, &out, &args), &out);
    assert_eq!(done.status.code(), Some(1), "{}", done.stderr);
    let error = done.summary["error"].as_str().unwrap().to_string();
    assert!(
        error.contains("time-master") && error.contains("skidsim resume"),
        "{error}"
    );
    let kept = rows(&out);
    assert_eq!(kept, done.summary["steps"].as_u64().unwrap());
    assert!(kept as f64 >= at * 1000.0 - 1.0, "{kept} rows");
    (dir, reference, out, done.summary)
}

/// `skidsim resume OUT FLAGS`, waited for with a timeout: (exit status, stdout, stderr).
fn resume(out: &Path, flags: &[&str]) -> (ExitStatus, String, String) {
    let child = Command::new(env!("CARGO_BIN_EXE_skidsim"))
        .arg("resume")
        .arg(out)
        .args(["--quiet", "--real-time", "20"])
        .args(flags)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut run = Guard(child);
    let status = run.wait_timeout(RUN_TIMEOUT);
    let (stdout, stderr) = run.take_output();
    (status, stdout, stderr)
}

/// Checks that a resume completed the run in `out` to the unfaulted digest, every row kept;
/// returns the final summary.
fn completed(
    out: &Path,
    reference: &str,
    (status, stdout, stderr): (ExitStatus, String, String),
) -> Value {
    assert!(status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("from its checkpoint of step"), "{stdout}");
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["digest"], reference);
    assert_eq!(rows(out), 30_000);
    assert!(!out.join("samples.before-resume.csv").exists());
    summary
}

/// The time-master cannot be replaced: the run ends with a clear report and every sample on
/// disk, and `skidsim resume` continues it from the last checkpoint to the unfaulted digest.
#[test]
fn a_killed_time_master_ends_the_run_which_resume_completes() {
    let (_dir, reference, out, summary) = run_whose_time_master_is_killed(&[]);
    assert_eq!(summary["network"]["secured"], false);
    completed(&out, &reference, resume(&out, &[]));
}

/// A secured run is resumed secured only: without credentials, resume refuses and says how;
/// with `--secure` it completes the run to the unfaulted digest.
#[test]
fn a_secured_run_is_resumed_secured() {
    let (_dir, reference, out, summary) = run_whose_time_master_is_killed(&["--secure"]);
    assert_eq!(summary["network"]["secured"], true);
    let (status, _, stderr) = resume(&out, &[]);
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("was secured") && stderr.contains("--secure"),
        "{stderr}"
    );
    assert!(
        out.join("samples.csv").exists(),
        "the refusal moved nothing"
    );
    let summary = completed(&out, &reference, resume(&out, &["--secure"]));
    assert_eq!(summary["network"]["secured"], true);
}

#[test]
fn resume_refuses_a_completed_run_and_a_missing_directory_clearly() {
    let dir = TempDir::new().unwrap();
    let scenario = shortened("paper.toml", 1.0, dir.path());
    let (_, out) = run_distributed(&scenario, &[]);
    for (path, says) in [
        (out.path().join("out"), "nothing to resume"),
        (dir.path().join("nowhere"), "cannot read"),
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_skidsim"))
            .arg("resume")
            .arg(&path)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{stderr}");
        assert!(stderr.contains(says), "{stderr}");
    }
}
