//! Termination loses nothing (docs/faults.md, "Termination"): SIGTERM, SIGHUP and SIGINT to
//! `skidsim run` or `skidsim resume`, alone or with its process group, stop every service it
//! started, leave whole rows, a summary and the last checkpoint, and `skidsim resume` continues
//! to the digest of the uninterrupted run; a SIGKILL of the supervisor leaves its services to
//! stop by themselves; the services run alone stop cleanly on SIGTERM.

mod common;

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use tempfile::TempDir;

use common::*;

/// The paper's run shortened to 30 s: checkpoints at 10 and 20 s.
const SECONDS: f64 = 30.0;
const SERVICES: [&str; 4] = [
    "time-master",
    "plant-service",
    "controller-service",
    "trajectory-service",
];

/// Whom a signal goes to.
#[derive(Clone, Copy, Debug)]
enum To {
    /// The `skidsim` process alone.
    Process,
    /// Its process group (as a terminal's Ctrl-C, or `kill -- -PGID`).
    Group,
}

/// `skidsim ARGS` in a process group of its own (so that a signal to the group spares this
/// test).
fn start(args: &[&str]) -> Guard {
    service_binary("time-master");
    let child = Command::new(env!("CARGO_BIN_EXE_skidsim"))
        .args(args)
        .arg("--quiet")
        .process_group(0)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    Guard(child)
}

fn signal(run: &Guard, to: To, signal: libc::c_int) {
    let pid = run.0.id() as libc::pid_t;
    let target = match to {
        To::Process => pid,
        To::Group => -pid,
    };
    // SAFETY: sends a signal to this test's child (or its group, which is the child's alone).
    assert_eq!(unsafe { libc::kill(target, signal) }, 0);
}

/// Waits (60 s at most) until the run has saved its checkpoint of 10 s and recorded past it.
fn wait_for_checkpoint(run: &mut Guard, out: &Path) {
    let deadline = Instant::now() + Duration::from_secs(60);
    let past_it = 11_000 * 800;
    while !(out.join("checkpoint.bin").exists()
        && std::fs::metadata(out.join("samples.csv")).map_or(0, |m| m.len()) > past_it)
    {
        assert!(Instant::now() < deadline, "no checkpoint within 60 s");
        if let Some(status) = run.0.try_wait().unwrap() {
            let (stdout, stderr) = run.take_output();
            panic!("the run ended early ({status}):\n{stdout}\n{stderr}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The services of run `run_id` still alive.
fn alive(run_id: &str) -> Vec<&'static str> {
    SERVICES
        .into_iter()
        .filter(|s| pid_of(s, run_id).is_some())
        .collect()
}

/// Waits until no service of `run_id` is left, at most `within`; returns how long it took.
fn services_gone(run_id: &str, within: Duration) -> Duration {
    let since = Instant::now();
    while !alive(run_id).is_empty() {
        assert!(
            since.elapsed() < within,
            "{:?} still alive {within:?} after the signal",
            alive(run_id)
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    since.elapsed()
}

/// The rows of samples.csv, each checked whole, up to (not counting) a torn last line if
/// `torn_end_allowed`.
fn whole_rows(out: &Path, torn_end_allowed: bool) -> u64 {
    let text = std::fs::read_to_string(out.join("samples.csv")).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    if torn_end_allowed && !text.ends_with('\n') {
        lines.pop();
    }
    assert!(
        torn_end_allowed || text.ends_with('\n'),
        "samples.csv ends in a torn row"
    );
    let fields = lines[0].split(',').count();
    for (i, line) in lines.iter().enumerate() {
        assert_eq!(line.split(',').count(), fields, "line {} is torn", i + 1);
    }
    lines.len() as u64 - 1
}

fn summary(out: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

/// `skidsim resume OUT` to its end: checks it completes the run to `reference`.
fn resumed_to(out: &Path, reference: &str) {
    let mut run = start(&["resume", &out.display().to_string()]);
    let status = run.wait_timeout(RUN_TIMEOUT);
    let (stdout, stderr) = run.take_output();
    assert!(status.success(), "{stdout}\n{stderr}");
    assert_eq!(summary(out)["digest"], reference, "{stderr}");
    assert_eq!(whole_rows(out, false), 30_000);
}

/// The shortened scenario, its reference digest, and the output folder.
fn setup() -> (TempDir, PathBuf, String, PathBuf) {
    let dir = TempDir::new().unwrap();
    let scenario = shortened("paper.toml", SECONDS, dir.path());
    let reference = in_process_digest(&scenario);
    let out = dir.path().join("out");
    (dir, scenario, reference, out)
}

/// `sig` to `skidsim run` (`to`) after its first checkpoint: the services are gone within two
/// seconds (the time is printed), it exits 1 with an interrupted summary of whole rows, and
/// resume completes the run to the unfaulted digest.
fn interrupted_run_resumes(sig: libc::c_int, to: To) {
    let (_dir, scenario, reference, out) = setup();
    let run_id = format!("term-{sig}-{to:?}-{}", std::process::id());
    let (scenario, out_text) = (scenario.display().to_string(), out.display().to_string());
    let mut run = start(&["run", &scenario, "--out", &out_text, "--run-id", &run_id]);
    wait_for_checkpoint(&mut run, &out);
    signal(&run, to, sig);
    let took = services_gone(&run_id, Duration::from_secs(2));
    eprintln!("signal {sig} to the {to:?}: every service gone after {took:?}");
    let status = run.wait_timeout(Duration::from_secs(30));
    let (_, stderr) = run.take_output();
    assert_eq!(status.code(), Some(1), "{stderr}");
    let summary = summary(&out);
    assert_eq!(summary["completed"], false);
    let error = summary["error"].as_str().unwrap();
    assert!(
        error.starts_with("interrupted") && error.contains("skidsim resume"),
        "{error}"
    );
    let rows = whole_rows(&out, false);
    assert_eq!(summary["steps"], rows);
    assert!(rows < 30_000, "the run was not interrupted: {rows} rows");
    resumed_to(&out, &reference);
}

#[test]
fn sigterm_to_skidsim_run_stops_everything_and_resume_completes_it() {
    interrupted_run_resumes(libc::SIGTERM, To::Process);
}

#[test]
fn sighup_to_skidsim_run_stops_everything_and_resume_completes_it() {
    interrupted_run_resumes(libc::SIGHUP, To::Process);
}

#[test]
fn sigint_to_skidsim_run_alone_stops_it_at_once_and_resume_completes_it() {
    interrupted_run_resumes(libc::SIGINT, To::Process);
}

#[test]
fn sigterm_to_the_process_group_stops_everything_and_resume_completes_it() {
    interrupted_run_resumes(libc::SIGTERM, To::Group);
}

/// A SIGKILL of `skidsim run` (no handler runs): its services stop within a few seconds by
/// themselves; the rows before the checkpoint are whole (the last one may be torn mid-write),
/// the summary written at the start says the run has not ended, and resume completes it.
#[test]
fn a_killed_supervisor_leaves_no_service_and_a_resumable_run() {
    let (_dir, scenario, reference, out) = setup();
    let run_id = format!("killed-{}", std::process::id());
    let (scenario, out_text) = (scenario.display().to_string(), out.display().to_string());
    let mut run = start(&["run", &scenario, "--out", &out_text, "--run-id", &run_id]);
    wait_for_checkpoint(&mut run, &out);
    signal(&run, To::Process, libc::SIGKILL);
    let took = services_gone(&run_id, Duration::from_secs(5));
    eprintln!("SIGKILL of the supervisor: every service gone after {took:?}");
    let _ = run.wait_timeout(Duration::from_secs(10));
    let summary = summary(&out);
    assert_eq!(summary["completed"], false);
    assert_eq!(summary["network"]["run_id"], run_id.as_str());
    assert!(whole_rows(&out, true) >= 10_000);
    resumed_to(&out, &reference);
}

/// SIGTERM to a `skidsim resume`: it stops as a run does, and a second resume completes it.
#[test]
fn sigterm_to_skidsim_resume_stops_it_and_another_resume_completes_it() {
    let (_dir, scenario, reference, out) = setup();
    let run_id = format!("first-{}", std::process::id());
    let (scenario, out_text) = (scenario.display().to_string(), out.display().to_string());
    let mut run = start(&["run", &scenario, "--out", &out_text, "--run-id", &run_id]);
    wait_for_checkpoint(&mut run, &out);
    signal(&run, To::Process, libc::SIGTERM);
    assert_eq!(run.wait_timeout(Duration::from_secs(30)).code(), Some(1));

    // The resume starts again from 10 s; it is stopped once it has recorded past 12 s.
    let mut resume = start(&["resume", &out_text]);
    let deadline = Instant::now() + Duration::from_secs(60);
    while std::fs::metadata(out.join("samples.csv")).map_or(0, |m| m.len()) < 12_000 * 800 {
        assert!(Instant::now() < deadline, "the resume recorded nothing");
        assert!(resume.0.try_wait().unwrap().is_none(), "the resume ended");
        std::thread::sleep(Duration::from_millis(20));
    }
    signal(&resume, To::Process, libc::SIGTERM);
    let took = services_gone(&run_id, Duration::from_secs(2));
    eprintln!("SIGTERM to skidsim resume: every service gone after {took:?}");
    let status = resume.wait_timeout(Duration::from_secs(30));
    let (_, stderr) = resume.take_output();
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("interrupted"), "{stderr}");
    whole_rows(&out, false);
    resumed_to(&out, &reference);
}

/// A service run alone, waited for after a SIGTERM: its exit code and its log.
fn stopped_alone(binary: &str, args: &[&str], ready: impl Fn() -> bool) -> (Option<i32>, String) {
    let child = Command::new(service_binary(binary))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut service = Guard(child);
    let deadline = Instant::now() + Duration::from_secs(30);
    while !ready() {
        assert!(Instant::now() < deadline, "{binary} did not start");
        assert!(service.0.try_wait().unwrap().is_none(), "{binary} ended");
        std::thread::sleep(Duration::from_millis(20));
    }
    signal(&service, To::Process, libc::SIGTERM);
    let status = service.wait_timeout(Duration::from_secs(5));
    let (_, stderr) = service.take_output();
    (status.code(), stderr)
}

/// SIGTERM to a time-master waiting for its participants, and to a plant waiting for its
/// time-master: each says it was stopped and exits 1.
#[test]
fn the_services_run_alone_stop_cleanly_on_sigterm() {
    let dir = TempDir::new().unwrap();
    let scenario = shortened("paper.toml", SECONDS, dir.path());
    let port = free_port();
    let listen = format!("tcp/127.0.0.1:{port}");
    let run_id = format!("alone-{}", std::process::id());
    let listening = || {
        std::net::TcpStream::connect_timeout(
            &std::net::SocketAddr::from(([127, 0, 0, 1], port)),
            Duration::from_millis(100),
        )
        .is_ok()
    };
    let scenario = scenario.display().to_string();
    let (code, log) = stopped_alone(
        "time-master",
        &[
            "--run-id",
            &run_id,
            "--scenario",
            &scenario,
            "--listen",
            &listen,
        ],
        listening,
    );
    assert_eq!(code, Some(1), "{log}");
    assert!(
        log.contains("the time-master was stopped by a signal"),
        "{log}"
    );

    let started = Instant::now();
    let (code, log) = stopped_alone(
        "plant-service",
        &["--run-id", &run_id, "--connect", &listen],
        || started.elapsed() > Duration::from_millis(500),
    );
    assert_eq!(code, Some(1), "{log}");
    assert!(log.contains("plant: stopped by a signal"), "{log}");
}
