//! A nemesis (docs/faults.md, "Nemesis"): seeded schedules of 3 to 6 faults a run, thrown at
//! distributed runs of three set-ups in turn:
//!
//! - **loopback**: `skidsim run`, its services on one network stack; faults: a service killed
//!   (SIGKILL) or hung (SIGSTOP until restarted), each service at most once; a service paused
//!   (SIGSTOP, then SIGCONT within the heartbeat timeout); a sample lost in flight (the test
//!   fault of `lockstep/src/lost_sample.rs`); and at most one of the time-master killed (then
//!   `skidsim resume`), the recorder's disk full (the output folder on a small tmpfs, filled
//!   by this test, then emptied for `skidsim resume`) and its output folder made unwritable
//!   (immutable, then writable again for `skidsim resume`);
//! - **Python controller**: the same with the controller a Python process (`skidsim run
//!   --controller clients/python/examples/paper_controller.py:PaperController`, the Rust
//!   controller's law, bit for bit), killed once and restarted by `skidsim run`;
//! - **hosts**: the services on hosts apart behind two routers (`common/hosts.rs`, this test
//!   their supervisor); faults: a service killed, hung or paused, a host's link cut and
//!   restored after 0.1 to 3 s, and router A killed and started again within the 1 s liveliness
//!   grace or beyond it.
//!
//! Every fault falls at a time of the recorded samples, so the seed alone reproduces the
//! schedule. The invariant, checked on every run: it ends with the digest of the unfaulted run,
//! or with exit 1 and a message naming its fault (the killed time-master, the full disk), and
//! then `skidsim resume`, once the fault is gone, ends with that digest; and it never goes longer
//! without recording a new sample than its detection and one recomputation explain
//! ([`PROGRESS_BOUND`]). Every run's longest time without
//! progress and each fault's recovery time are printed, and a table of them at the end.
//!
//! `SKIDSIM_NEMESIS_SEED` (default 1) and `SKIDSIM_NEMESIS_RUNS` (default 3, the CI's: one run
//! of each set-up) choose the schedules, `SKIDSIM_NEMESIS_ONLY=I` replays run I alone, and
//! `SKIDSIM_NEMESIS_LOGS=DIR` keeps every run's logs in `DIR/run-I`,
//! `SKIDSIM_NEMESIS_RUN_TIMEOUT=S` gives each run (and its resume) S seconds instead of 180. The hosts set-up needs root (network namespaces), the
//! disk-full and unwritable-folder faults too (a tmpfs, `chattr +i`), and the Python controller the checkout's `.venv`; a run that
//! cannot have them says it was skipped (in CI it fails).

mod common;

use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tempfile::TempDir;

use common::hosts::{deployment, Deployment, Layout};
use common::*;

/// The paper's run shortened to 20 s: checkpoints at 0 and 10 s.
const SECONDS: f64 = 20.0;
/// Kills and hangs fall where the service still has steps to compute (it may run the grant
/// window, 4.096 s, ahead of the recorder): see `recovery.rs`.
const LAST_KILL: f64 = SECONDS - 4.096 - 1.0;
const PARTICIPANTS: [&str; 3] = ["plant-service", "controller-service", "trajectory-service"];
/// The longest a run may go without recording a new sample is this (wall seconds) plus the time
/// the run takes, at its own mean rate, to compute [`RECOMPUTED`] seconds of it: a lost service
/// is noticed within 1.5 s (hung) or 1 s (gone), a stall within 3 s, a restart takes a second
/// or two, and then the steps from the last checkpoint (at most 10 s of the run before) are
/// computed again without a new row; a fault during that recomputation starts it over once
/// more. A longer stretch is a fault that waited for a timeout rather than its detection.
const PROGRESS_BOUND: f64 = 15.0;

/// How long a run (or its resume) may take in all: `SKIDSIM_NEMESIS_RUN_TIMEOUT` seconds, by
/// default [`RUN_TIMEOUT`]. A loaded machine runs the long campaign several times slower; the
/// bound on progress, not this, is the invariant.
fn run_timeout() -> Duration {
    std::env::var("SKIDSIM_NEMESIS_RUN_TIMEOUT")
        .ok()
        .map(|v| match v.parse::<f64>() {
            Ok(s) if s > 0.0 => Duration::from_secs_f64(s),
            _ => panic!("SKIDSIM_NEMESIS_RUN_TIMEOUT={v}: not a number of seconds > 0"),
        })
        .unwrap_or(RUN_TIMEOUT)
}
/// Two checkpoint intervals.
const RECOMPUTED: f64 = 20.0;
/// A stretch without a new sample shorter than this is the recorder's batching, not a fault.
const HELD_UP: f64 = 0.5;
/// The Python controller, in the place of the controller service.
const PYTHON_CONTROLLER: &str = "clients/python/examples/paper_controller.py:PaperController";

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

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Setup {
    Loopback,
    Hosts,
    PythonController,
}

/// Run `i` is of set-up `i % 3`: the CI's three runs have one of each.
const SETUPS: [Setup; 3] = [Setup::Loopback, Setup::Hosts, Setup::PythonController];

/// A fault at a time of the recorded samples (seconds).
#[derive(Clone, Debug)]
enum Fault {
    /// SIGKILL (`skidsim run --kill SERVICE@T` on loopback).
    Kill(&'static str, f64),
    /// SIGSTOP until the time-master finds it hung and it is restarted.
    Hang(&'static str, f64),
    /// SIGSTOP, and SIGCONT this many wall seconds later.
    Pause(&'static str, f64, f64),
    /// The state sample of this step not sent in the first epoch.
    LoseSample(u64),
    /// `skidsim run --kill time-master@T`, then `skidsim resume`.
    KillTimeMaster(f64),
    /// The output folder's filesystem filled, then emptied for `skidsim resume`.
    DiskFull(f64),
    /// The output folder made unwritable, then writable again for `skidsim resume`.
    Unwritable(f64),
    /// The Python controller killed (`--kill controller-service@T`), restarted by `skidsim run`.
    KillPython(f64),
    /// A host's links down for this many wall seconds.
    CutLink(&'static str, f64, f64),
    /// Router A killed, started again this many wall seconds later.
    KillRouter(f64, f64),
}

impl Fault {
    fn at(&self) -> f64 {
        match *self {
            Fault::Kill(_, at)
            | Fault::Hang(_, at)
            | Fault::Pause(_, at, _)
            | Fault::KillTimeMaster(at)
            | Fault::DiskFull(at)
            | Fault::Unwritable(at)
            | Fault::KillPython(at)
            | Fault::CutLink(_, at, _)
            | Fault::KillRouter(at, _) => at,
            Fault::LoseSample(step) => step as f64 / 1000.0,
        }
    }

    /// The kind, for the recovery times.
    fn kind(&self) -> &'static str {
        match self {
            Fault::Kill(..) => "service killed",
            Fault::Hang(..) => "service hung",
            Fault::Pause(..) => "service paused",
            Fault::LoseSample(_) => "sample lost",
            Fault::KillTimeMaster(_) => "time-master killed, resumed",
            Fault::DiskFull(_) => "disk full, resumed",
            Fault::Unwritable(_) => "output folder unwritable, resumed",
            Fault::KillPython(_) => "Python controller killed",
            Fault::CutLink(..) => "link cut",
            Fault::KillRouter(_, down) if *down < 1.0 => "router killed within the grace",
            Fault::KillRouter(..) => "router killed beyond the grace",
        }
    }

    /// Whether the run ends with it (exit 1), to be resumed.
    fn ends_the_run(&self) -> bool {
        matches!(
            self,
            Fault::KillTimeMaster(_) | Fault::DiskFull(_) | Fault::Unwritable(_)
        )
    }
}

/// 3 to 6 faults for a run of `setup`: each participant service killed or hung at most once,
/// at most one lost sample, one fault that ends the run and one router killed.
fn schedule(setup: Setup, draw: &mut Draw) -> Vec<Fault> {
    let count = 3 + (draw.next() % 4) as usize;
    let mut faults: Vec<Fault> = vec![];
    let mut used: Vec<&str> = vec![];
    if setup == Setup::PythonController {
        faults.push(Fault::KillPython(draw.time(0.5, LAST_KILL)));
        used.push("controller-service");
    }
    let has = |faults: &[Fault], f: fn(&Fault) -> bool| faults.iter().any(f);
    while faults.len() < count {
        let fault = match (setup, draw.next() % 6) {
            (_, 0 | 1) => {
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
            (_, 2) => {
                let service = draw.pick(&PARTICIPANTS);
                // The Python controller's process is found by `skidsim run` only.
                if setup == Setup::PythonController && service == "controller-service" {
                    continue;
                }
                Fault::Pause(service, draw.time(0.5, LAST_KILL), draw.time(0.1, 1.0))
            }
            (Setup::Hosts, 3 | 4) => Fault::CutLink(
                draw.pick(&PARTICIPANTS),
                draw.time(0.5, LAST_KILL),
                draw.time(0.1, 3.0),
            ),
            (Setup::Hosts, 5) if !has(&faults, |f| matches!(f, Fault::KillRouter(..))) => {
                let down = match draw.next() % 2 {
                    0 => draw.time(0.1, 0.9),
                    _ => draw.time(1.2, 3.0),
                };
                Fault::KillRouter(draw.time(0.5, LAST_KILL), down)
            }
            (Setup::Hosts, _) => continue,
            (_, 3) if !has(&faults, |f| matches!(f, Fault::LoseSample(_))) => {
                Fault::LoseSample(draw.time(1.0, SECONDS - 1.0) as u64 * 1000)
            }
            (_, 4) if !has(&faults, Fault::ends_the_run) => {
                Fault::KillTimeMaster(draw.time(10.5, SECONDS - 1.0))
            }
            (_, 5) if !has(&faults, Fault::ends_the_run) => {
                let at = draw.time(1.0, SECONDS - 1.0);
                match draw.next() % 2 {
                    0 => Fault::DiskFull(at),
                    _ => Fault::Unwritable(at),
                }
            }
            _ => continue,
        };
        faults.push(fault);
    }
    faults
}

/// The recorder's progress over wall time: samples.csv's rows, counted by a thread of its own
/// every 20 ms.
struct Progress {
    rows: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: JoinHandle<Vec<(f64, u64)>>,
}

impl Progress {
    fn watch(csv: PathBuf) -> Progress {
        let rows = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let (r, s) = (rows.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let started = Instant::now();
            let (mut offset, mut lines, mut most) = (0u64, 0u64, 0u64);
            let mut events = vec![];
            let mut buffer = vec![0u8; 1 << 20];
            while !s.load(Ordering::Relaxed) {
                if let Ok(mut file) = std::fs::File::open(&csv) {
                    let len = file.metadata().map_or(0, |m| m.len());
                    if len < offset {
                        // Written again from its start.
                        (offset, lines) = (0, 0);
                    }
                    if file.seek(SeekFrom::Start(offset)).is_ok() {
                        while let Ok(n) = file.read(&mut buffer) {
                            if n == 0 {
                                break;
                            }
                            offset += n as u64;
                            lines += buffer[..n].iter().filter(|b| **b == b'\n').count() as u64;
                        }
                    }
                }
                let recorded = lines.saturating_sub(1);
                if recorded > most {
                    most = recorded;
                    r.store(most, Ordering::Relaxed);
                    events.push((started.elapsed().as_secs_f64(), most));
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            events
        });
        Progress { rows, stop, thread }
    }

    fn rows(&self) -> u64 {
        self.rows.load(Ordering::Relaxed)
    }

    /// (wall seconds, rows) at every new most rows recorded.
    fn stop(self) -> Vec<(f64, u64)> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().unwrap()
    }
}

/// The bound of a run's longest time without a new row ([`PROGRESS_BOUND`]).
fn progress_bound(events: &[(f64, u64)]) -> f64 {
    let (Some(first), Some(last)) = (events.first(), events.last()) else {
        return PROGRESS_BOUND;
    };
    let rate = (last.1 - first.1) as f64 / (last.0 - first.0).max(1e-3);
    PROGRESS_BOUND + RECOMPUTED * 1000.0 / rate.max(1.0)
}

/// The longest time between two new rows, from the first to the last.
fn longest_without_progress(events: &[(f64, u64)]) -> f64 {
    events
        .windows(2)
        .map(|w| w[1].0 - w[0].0)
        .fold(0.0, f64::max)
}

/// A fault's recovery time: from the last new row before its time to the end of the longest
/// stretch without a new row that begins within 5 s after it; 0 when it held nothing up
/// (no such stretch of [`HELD_UP`]).
fn recovery_time(events: &[(f64, u64)], fault: &Fault) -> f64 {
    let row = (fault.at() * 1000.0) as u64;
    let Some(&(from, _)) = events.iter().rev().find(|(_, rows)| *rows < row) else {
        return 0.0;
    };
    events
        .windows(2)
        .filter(|w| w[1].0 > from && w[0].0 < from + 5.0 && w[1].0 - w[0].0 >= HELD_UP)
        .max_by(|a, b| (a[1].0 - a[0].0).total_cmp(&(b[1].0 - b[0].0)))
        .map_or(0.0, |w| w[1].0 - from)
}

/// Where the test inflicts its faults.
enum Target<'a> {
    /// `skidsim run`'s services, found by their run id; the output folder's disk, and the
    /// output folder.
    Loopback {
        run_id: &'a str,
        disk: Option<&'a Tmpfs>,
        folder: Option<&'a Unwritable>,
    },
    Hosts(&'a mut Deployment),
}

impl Target<'_> {
    /// The pid of a participant service.
    fn pid(&self, service: &str) -> Option<i32> {
        match self {
            Target::Loopback { run_id, .. } => pid_of(service, run_id),
            Target::Hosts(d) => d.processes.get(host_of(service)).map(|g| g.0.id() as i32),
        }
    }
}

/// The name of a service's process and host in a deployment: `plant` for `plant-service`.
fn host_of(service: &str) -> &'static str {
    ["plant", "controller", "trajectory"]
        .into_iter()
        .find(|h| service.starts_with(h))
        .unwrap()
}

fn signal(pid: i32, signal: i32) {
    // SAFETY: signals to a process of this test's run.
    unsafe { libc::kill(pid, signal) };
}

/// What undoes a fault, when.
enum Undo {
    Cont(i32),
    Link(&'static str),
    Router,
}

/// The faults this test inflicts itself (`skidsim run` inflicts its `--kill` and `--hang`),
/// each once the recorder has recorded up to its time.
struct Driver {
    todo: Vec<Fault>,
    undo: Vec<(Instant, Undo)>,
}

impl Driver {
    fn new(setup: Setup, faults: &[Fault]) -> Driver {
        let todo = faults
            .iter()
            .filter(|f| match setup {
                Setup::Hosts => true,
                _ => matches!(
                    f,
                    Fault::Pause(..) | Fault::DiskFull(_) | Fault::Unwritable(_)
                ),
            })
            .cloned()
            .collect();
        Driver { todo, undo: vec![] }
    }

    fn tick(&mut self, rows: u64, target: &mut Target) {
        let now = Instant::now();
        let (due, later): (Vec<_>, Vec<_>) = self.undo.drain(..).partition(|(at, _)| *at <= now);
        self.undo = later;
        for (_, undo) in due {
            Self::apply(undo, target);
        }
        let (due, later): (Vec<_>, Vec<_>) = self
            .todo
            .drain(..)
            .partition(|f| rows as f64 >= f.at() * 1000.0);
        self.todo = later;
        for fault in due {
            self.inflict(&fault, target);
        }
    }

    fn inflict(&mut self, fault: &Fault, target: &mut Target) {
        let after = |seconds: f64| Instant::now() + Duration::from_secs_f64(seconds);
        match (fault, &mut *target) {
            (Fault::Pause(service, _, length), _) => match target.pid(service) {
                Some(pid) => {
                    signal(pid, libc::SIGSTOP);
                    self.undo.push((after(*length), Undo::Cont(pid)));
                }
                None => eprintln!("pause of {service}: not running"),
            },
            (Fault::Hang(service, _), _) => target.pid(service).map_or((), |pid| {
                signal(pid, libc::SIGSTOP);
            }),
            (Fault::Kill(service, _), _) => target.pid(service).map_or((), |pid| {
                signal(pid, libc::SIGKILL);
            }),
            (
                Fault::DiskFull(_),
                Target::Loopback {
                    disk: Some(disk), ..
                },
            ) => disk.fill(),
            (
                Fault::Unwritable(_),
                Target::Loopback {
                    folder: Some(folder),
                    ..
                },
            ) => folder.freeze(),
            (Fault::CutLink(service, _, length), Target::Hosts(d)) => {
                let host = host_of(service);
                d.host(host).set_linked(false);
                self.undo.push((after(*length), Undo::Link(host)));
            }
            (Fault::KillRouter(_, down), Target::Hosts(d)) => {
                drop(d.routers[0].take());
                self.undo.push((after(*down), Undo::Router));
            }
            (fault, _) => panic!("{fault:?} is not inflicted by this test here"),
        }
    }

    fn apply(undo: Undo, target: &mut Target) {
        match (undo, target) {
            (Undo::Cont(pid), _) => signal(pid, libc::SIGCONT),
            (Undo::Link(host), Target::Hosts(d)) => d.host(host).set_linked(true),
            (Undo::Router, Target::Hosts(d)) => d.start_router(0),
            _ => unreachable!("only a deployment has links and routers"),
        }
    }

    /// Undoes what is still to be undone (a run that ended before).
    fn finish(&mut self, target: &mut Target) {
        for (_, undo) in self.undo.drain(..) {
            Self::apply(undo, target);
        }
    }
}

/// How a run ended.
#[derive(Debug)]
enum Outcome {
    /// With a digest, directly.
    Digest(String),
    /// Exit 1 naming its fault; then `skidsim resume` gave this digest, or failed so.
    FailedLoudly(&'static str, Result<String, String>),
    /// Any other end.
    Unexplained(String),
}

/// A run's end: its outcome, its progress (`Progress::stop`) and the digest it must end with.
struct Ended {
    outcome: Outcome,
    events: Vec<(f64, u64)>,
    reference: String,
}

/// `skidsim ARGS` run to its end while `driver` inflicts its faults; (exit code, stderr).
fn supervised(
    mut cmd: Command,
    progress: &Progress,
    driver: &mut Driver,
    target: &mut Target,
) -> Result<(Option<i32>, String), String> {
    let mut run = Guard(
        cmd.stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // Read as it comes: a full pipe would block the supervisor.
    let stderr = run.0.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        let _ = std::io::BufReader::new(stderr).read_to_string(&mut text);
        text
    });
    let within = run_timeout();
    let deadline = Instant::now() + within;
    let status = loop {
        if let Some(status) = run.0.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            return Err(format!("no end within {within:?}"));
        }
        driver.tick(progress.rows(), target);
        std::thread::sleep(Duration::from_millis(20));
    };
    driver.finish(target);
    Ok((status.code(), reader.join().unwrap()))
}

fn skidsim() -> Command {
    Command::new(env!("CARGO_BIN_EXE_skidsim"))
}

fn digest_in(out: &Path) -> Result<String, String> {
    let text = std::fs::read_to_string(out.join("summary.json"))
        .map_err(|e| format!("summary.json: {e}"))?;
    let summary: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("summary.json: {e}"))?;
    summary["digest"]
        .as_str()
        .map(String::from)
        .ok_or_else(|| "no digest in summary.json".into())
}

/// A run of `skidsim run` (loopback, or the Python controller) under `faults`.
fn run_locally(
    setup: Setup,
    faults: &[Fault],
    scenario: &Path,
    reference: &str,
    dir: &Path,
    i: u64,
) -> Result<Ended, String> {
    let run_id = &format!("nemesis-{}-{i}", std::process::id());
    let disk = match faults.iter().any(|f| matches!(f, Fault::DiskFull(_))) {
        true => Some(Tmpfs::mount(&dir.join("disk"), 96)?),
        false => None,
    };
    let out = disk
        .as_ref()
        .map_or(dir.to_path_buf(), |d| d.0.clone())
        .join("out");
    let folder = match faults.iter().any(|f| matches!(f, Fault::Unwritable(_))) {
        true => Some(Unwritable::at(&out)?),
        false => None,
    };
    let mut cmd = skidsim();
    cmd.arg("run")
        .arg(scenario)
        .arg("--out")
        .arg(&out)
        .args(["--quiet", "--run-id", run_id]);
    if setup == Setup::PythonController {
        let python = repo().join(".venv/bin/python");
        if !python.exists() {
            return Err(format!("no {} (scripts/test makes it)", python.display()));
        }
        cmd.arg("--controller").arg(repo().join(PYTHON_CONTROLLER));
    }
    for fault in faults {
        match fault {
            Fault::Kill(service, at) => cmd.arg("--kill").arg(format!("{service}@{at}")),
            Fault::Hang(service, at) => cmd.arg("--hang").arg(format!("{service}@{at}")),
            Fault::KillTimeMaster(at) => cmd.arg("--kill").arg(format!("time-master@{at}")),
            Fault::KillPython(at) => cmd.arg("--kill").arg(format!("controller-service@{at}")),
            Fault::LoseSample(step) => {
                cmd.env(skidsim_lockstep::lost_sample::VAR, format!("state@{step}"))
            }
            _ => &mut cmd,
        };
    }
    let progress = Progress::watch(out.join("samples.csv"));
    let mut driver = Driver::new(setup, faults);
    let mut target = Target::Loopback {
        run_id,
        disk: disk.as_ref(),
        folder: folder.as_ref(),
    };
    let outcome = match supervised(cmd, &progress, &mut driver, &mut target) {
        Err(why) => Outcome::Unexplained(why),
        Ok((Some(0), _)) => match digest_in(&out) {
            Ok(digest) => Outcome::Digest(digest),
            Err(why) => Outcome::Unexplained(why),
        },
        Ok((Some(1), stderr)) => match named_fault(faults, &stderr) {
            Some(cause) => {
                if let Some(disk) = &disk {
                    disk.free();
                }
                if let Some(folder) = &folder {
                    folder.thaw();
                }
                let mut resume = skidsim();
                resume.arg("resume").arg(&out).arg("--quiet");
                let mut none = Driver {
                    todo: vec![],
                    undo: vec![],
                };
                let then = match supervised(resume, &progress, &mut none, &mut target) {
                    Ok((Some(0), _)) => digest_in(&out),
                    Ok((code, stderr)) => Err(format!("the resume: exit {code:?}: {stderr}")),
                    Err(why) => Err(format!("the resume: {why}")),
                };
                Outcome::FailedLoudly(cause, then)
            }
            None => Outcome::Unexplained(format!("exit 1: {stderr}")),
        },
        Ok((code, stderr)) => Outcome::Unexplained(format!("exit {code:?}: {stderr}")),
    };
    keep_logs(&out.join("logs"), i);
    Ok(Ended {
        outcome,
        events: progress.stop(),
        reference: reference.to_string(),
    })
}

/// The fault of `faults` that a failed run's message names, if it names one.
fn named_fault(faults: &[Fault], stderr: &str) -> Option<&'static str> {
    faults.iter().find_map(|f| match f {
        Fault::KillTimeMaster(_)
            if stderr.contains("time-master") && stderr.contains("skidsim resume") =>
        {
            Some("the time-master killed")
        }
        Fault::DiskFull(_) if stderr.contains("No space left on device") => Some("disk full"),
        Fault::Unwritable(_) if stderr.contains("Operation not permitted") => {
            Some("the output folder unwritable")
        }
        _ => None,
    })
}

/// Copies a run's logs (a folder) to `$SKIDSIM_NEMESIS_LOGS/run-I`, if that is set: the
/// campaign keeps the logs of every run there, for the runs that went wrong.
fn keep_logs(logs: &Path, i: u64) {
    let Some(keep) = std::env::var_os("SKIDSIM_NEMESIS_LOGS") else {
        return;
    };
    let to = Path::new(&keep).join(format!("run-{i}"));
    let _ = std::fs::create_dir_all(&to);
    for entry in std::fs::read_dir(logs).into_iter().flatten().flatten() {
        let _ = std::fs::copy(entry.path(), to.join(entry.file_name()));
    }
}

/// A run on hosts apart under `faults`, this test its supervisor.
fn run_on_hosts(faults: &[Fault], i: u64) -> Result<Ended, String> {
    let mut d = deployment("nemesis", Layout::TwoRouters, SECONDS, false)
        .ok_or("no network namespaces here")?;
    let reference = in_process_digest(&d.scenario);
    d.start();
    let progress = Progress::watch(d.out().join("samples.csv"));
    let mut driver = Driver::new(Setup::Hosts, faults);
    let end = d.supervise(run_timeout(), &mut |d| {
        driver.tick(progress.rows(), &mut Target::Hosts(d))
    });
    driver.finish(&mut Target::Hosts(&mut d));
    let outcome = match end {
        Ok(summary) => match summary["digest"].as_str() {
            Some(digest) => Outcome::Digest(digest.to_string()),
            None => Outcome::Unexplained(format!("no digest: {summary}")),
        },
        Err(why) => Outcome::Unexplained(format!("{why}\n{}", d.logs())),
    };
    keep_logs(&d.dir.path().join("logs"), i);
    Ok(Ended {
        outcome,
        events: progress.stop(),
        reference,
    })
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The faults a run received: none after one that ended it (its resume runs without them).
fn received(faults: &[Fault]) -> Vec<Fault> {
    let end = faults
        .iter()
        .filter(|f| f.ends_the_run())
        .map(Fault::at)
        .fold(f64::INFINITY, f64::min);
    faults.iter().filter(|f| f.at() <= end).cloned().collect()
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

#[test]
fn every_run_under_a_seeded_schedule_of_faults_ends_with_the_unfaulted_digest_or_loudly() {
    let seed = env_u64("SKIDSIM_NEMESIS_SEED", 1);
    let runs = env_u64("SKIDSIM_NEMESIS_RUNS", 3);
    // One run of them, to replay it: the schedules before it are drawn all the same.
    let only = std::env::var("SKIDSIM_NEMESIS_ONLY")
        .ok()
        .and_then(|v| v.parse::<u64>().ok());
    let dir = TempDir::new().unwrap();
    let scenario = shortened("paper.toml", SECONDS, dir.path());
    let local_reference = in_process_digest(&scenario);
    let mut draw = Draw(seed);
    let (mut completed, mut skipped, mut longest) = (0, 0, 0.0f64);
    let mut loud: BTreeMap<&str, usize> = BTreeMap::new();
    let mut bad: Vec<String> = vec![];
    let mut recoveries: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    for i in 0..runs {
        let setup = SETUPS[i as usize % SETUPS.len()];
        let faults = schedule(setup, &mut draw);
        if only.is_some_and(|only| only != i) {
            continue;
        }
        let run = format!("seed {seed}, run {i} ({setup:?}, {faults:?})");
        eprintln!("{run}");
        let started = Instant::now();
        let run_dir = dir.path().join(format!("run-{i}"));
        std::fs::create_dir(&run_dir).unwrap();
        let ended = match setup {
            Setup::Hosts => run_on_hosts(&faults, i),
            _ => run_locally(setup, &faults, &scenario, &local_reference, &run_dir, i),
        };
        let Ended {
            outcome,
            events,
            reference,
        } = match ended {
            Ok(ended) => ended,
            Err(why) => {
                assert!(std::env::var_os("CI").is_none(), "{run}: {why}");
                use std::io::Write;
                let _ = writeln!(std::io::stderr(), "SKIPPED, NOT PASSED: {run}: {why}");
                skipped += 1;
                continue;
            }
        };
        let stretch = longest_without_progress(&events);
        let bound = progress_bound(&events);
        longest = longest.max(stretch);
        let mut times = vec![];
        for fault in received(&faults) {
            let t = recovery_time(&events, &fault);
            times.push(format!("{}: {t:.2} s", fault.kind()));
            recoveries.entry(fault.kind()).or_default().push(t);
        }
        match &outcome {
            Outcome::Digest(d) if *d == reference => completed += 1,
            Outcome::FailedLoudly(cause, Ok(d)) if *d == reference => {
                *loud.entry(cause).or_default() += 1
            }
            Outcome::Unexplained(why) => bad.push(format!("{run}: {why}")),
            other => bad.push(format!("{run}: another digest: {other:?}")),
        }
        if stretch > bound {
            bad.push(format!(
                "{run}: {stretch:.1} s without a new sample (the bound: {bound:.1} s)"
            ));
        }
        eprintln!(
            "seed {seed}, run {i}: {outcome:?} after {:.1} s; longest without progress {stretch:.2} s (bound {bound:.1} s); recoveries: {}",
            started.elapsed().as_secs_f64(),
            times.join(", ")
        );
    }
    eprintln!("seed {seed}, {runs} runs: {completed} with the unfaulted digest, {loud:?} failed loudly then resumed to it, {} otherwise, {skipped} skipped; longest without progress {longest:.2} s", bad.len());
    for (kind, times) in &recoveries {
        let held = times.iter().filter(|t| **t > 0.0).count();
        eprintln!(
            "  {kind}: {} faults, {held} held the run up, median recovery {:.2} s, longest {:.2} s",
            times.len(),
            median(times.clone()),
            times.iter().copied().fold(0.0, f64::max)
        );
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}
