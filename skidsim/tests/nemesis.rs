//! A nemesis of process faults (docs/faults.md, "Nemesis"): seeded schedules of 3 faults a run,
//! drawn from a service killed (SIGKILL) or hung (SIGSTOP until restarted), a service paused
//! (SIGSTOP, then SIGCONT within the heartbeat timeout), a sample lost in flight (the test
//! fault of `lockstep/src/lost_sample.rs`) and the time-master killed (then `skidsim resume`).
//! Every run must end with the digest of the unfaulted run, directly or through its resume;
//! any other end fails the test, naming the seed and the schedule.
//!
//! `SKIDSIM_NEMESIS_SEED` (default 1) and `SKIDSIM_NEMESIS_RUNS` (default 2, the CI's) choose
//! the schedules: the seed alone reproduces them.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use tempfile::TempDir;

use common::*;

/// The paper's run shortened to 20 s: checkpoints at 0 and 10 s.
const SECONDS: f64 = 20.0;
/// Kills and hangs fall where the service still has steps to compute (it may run the grant
/// window, 4.096 s, ahead of the recorder): see `recovery.rs`.
const LAST_KILL: f64 = SECONDS - 4.096 - 1.0;
const PARTICIPANTS: [&str; 3] = ["plant-service", "controller-service", "trajectory-service"];

/// SplitMix64: a seeded sequence, the same on every machine.
struct Draw(u64);

impl Draw {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// In [lo, hi), to the millisecond.
    fn time(&mut self, lo: f64, hi: f64) -> f64 {
        let x = (self.next() >> 11) as f64 / (1u64 << 53) as f64;
        ((lo + (hi - lo) * x) * 1000.0).round() / 1000.0
    }

    fn pick<T: Copy>(&mut self, items: &[T]) -> T {
        items[(self.next() % items.len() as u64) as usize]
    }
}

#[derive(Clone, Debug)]
enum Fault {
    /// `skidsim run --kill SERVICE@T`.
    Kill(&'static str, f64),
    /// `skidsim run --hang SERVICE@T`: stopped until the time-master finds it hung.
    Hang(&'static str, f64),
    /// SIGSTOP after this long (wall seconds from the start), SIGCONT this long after.
    Pause(&'static str, f64, f64),
    /// The state sample of this step not sent in the first epoch.
    LoseSample(u64),
    /// `skidsim run --kill time-master@T`, then `skidsim resume`.
    KillTimeMaster(f64),
}

/// Three faults: each participant service killed or hung at most once, one lost sample and one
/// killed time-master at most.
fn schedule(draw: &mut Draw) -> Vec<Fault> {
    let mut faults: Vec<Fault> = vec![];
    let mut used: Vec<&str> = vec![];
    while faults.len() < 3 {
        let fault = match draw.next() % 5 {
            0 | 1 => {
                let service = draw.pick(&PARTICIPANTS);
                if used.contains(&service) {
                    continue;
                }
                used.push(service);
                match draw.next() % 2 {
                    0 => Fault::Kill(service, draw.time(0.5, LAST_KILL)),
                    _ => Fault::Hang(service, draw.time(0.5, LAST_KILL)),
                }
            }
            2 => Fault::Pause(
                draw.pick(&PARTICIPANTS),
                draw.time(1.0, 6.0),
                draw.time(0.1, 1.0),
            ),
            3 if !faults.iter().any(|f| matches!(f, Fault::LoseSample(_))) => {
                Fault::LoseSample(draw.time(1.0, SECONDS - 1.0) as u64 * 1000)
            }
            4 if !faults.iter().any(|f| matches!(f, Fault::KillTimeMaster(_))) => {
                Fault::KillTimeMaster(draw.time(10.5, SECONDS - 1.0))
            }
            _ => continue,
        };
        faults.push(fault);
    }
    faults
}

/// Runs the shortened paper run under `faults`; resumes it if its time-master was killed.
/// Returns the final digest, or why the run did not end with one.
fn run_under(
    faults: &[Fault],
    scenario: &Path,
    out: &Path,
    run_id: &str,
) -> Result<String, String> {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_skidsim"));
    cmd.arg("run")
        .arg(scenario)
        .arg("--out")
        .arg(out)
        .args(["--quiet", "--run-id", run_id])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut pauses = vec![];
    for fault in faults {
        match fault {
            Fault::Kill(service, at) => cmd.arg("--kill").arg(format!("{service}@{at}")),
            Fault::Hang(service, at) => cmd.arg("--hang").arg(format!("{service}@{at}")),
            Fault::KillTimeMaster(at) => cmd.arg("--kill").arg(format!("time-master@{at}")),
            Fault::LoseSample(step) => {
                cmd.env(skidsim_lockstep::lost_sample::VAR, format!("state@{step}"))
            }
            Fault::Pause(service, after, length) => {
                pauses.push((*service, *after, *length));
                &mut cmd
            }
        };
    }
    let run = Guard(cmd.spawn().unwrap());
    let started = Instant::now();
    for (service, after, length) in pauses {
        std::thread::sleep(Duration::from_secs_f64(after).saturating_sub(started.elapsed()));
        let Some(pid) = pid_of(service, run_id) else {
            eprintln!("pause of {service}: not running at {after} s");
            continue;
        };
        // SAFETY: signals to a service of this test's run.
        unsafe { libc::kill(pid, libc::SIGSTOP) };
        std::thread::sleep(Duration::from_secs_f64(length));
        // SAFETY: as above.
        unsafe { libc::kill(pid, libc::SIGCONT) };
    }
    let done = finish(run, out);
    let killed_master = faults.iter().any(|f| matches!(f, Fault::KillTimeMaster(_)));
    let summary = match (done.status.code(), killed_master) {
        (Some(0), _) => done.summary,
        (Some(1), true) if done.stderr.contains("skidsim resume") => {
            let child = Command::new(env!("CARGO_BIN_EXE_skidsim"))
                .arg("resume")
                .arg(out)
                .arg("--quiet")
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            let resumed = finish(Guard(child), out);
            if resumed.status.code() != Some(0) {
                return Err(format!("the resume failed: {}", resumed.stderr));
            }
            resumed.summary
        }
        (code, _) => return Err(format!("exit {code:?}: {}", done.stderr)),
    };
    summary["digest"]
        .as_str()
        .map(String::from)
        .ok_or_else(|| "no digest in summary.json".to_string())
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[test]
fn every_run_under_a_seeded_schedule_of_process_faults_ends_with_the_unfaulted_digest() {
    let seed = env_u64("SKIDSIM_NEMESIS_SEED", 1);
    let runs = env_u64("SKIDSIM_NEMESIS_RUNS", 2);
    let dir = TempDir::new().unwrap();
    let scenario = shortened("paper.toml", SECONDS, dir.path());
    let reference = in_process_digest(&scenario);
    let mut draw = Draw(seed);
    for i in 0..runs {
        let faults = schedule(&mut draw);
        eprintln!("seed {seed}, run {i}: {faults:?}");
        let out = dir.path().join(format!("run-{i}"));
        let run_id = format!("nemesis-{}-{i}", std::process::id());
        let started = Instant::now();
        match run_under(&faults, &scenario, &out, &run_id) {
            Ok(digest) => assert_eq!(
                digest, reference,
                "seed {seed}, run {i}, {faults:?}: another digest"
            ),
            Err(why) => panic!("seed {seed}, run {i}, {faults:?}: {why}"),
        }
        eprintln!(
            "seed {seed}, run {i}: the unfaulted digest after {:.1} s",
            started.elapsed().as_secs_f64()
        );
    }
}
