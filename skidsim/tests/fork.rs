//! Forks (`skidsim resume BASE --at T --scenario CASE --out DIR`): a case started from the base
//! run's kept checkpoint at T gives the digest of the same case run from step 0, for every kind
//! of fault, a terrain change in the scenario and one injected through an event log, in-process
//! and distributed; and a case that is not the base's run before T is refused with a clear
//! error.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{digest, finish, start_run};
use skidsim_model::events::{Event, ScheduledEvent};
use skidsim_model::terrain::Friction;
use tempfile::TempDir;

/// The base: the paper's disturbed run (noise, whose generators a checkpoint must carry), 8 s,
/// a checkpoint every 2 s; forks start at 4 s.
const DURATION: f64 = 8.0;
const AT: &str = "4";

fn base_scenario(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(common::scenario("paper-disturbed.toml")).unwrap();
    let mut lines: Vec<String> = Vec::new();
    for line in text.lines() {
        if line.starts_with("duration = ") {
            lines.push(format!("duration = {DURATION}"));
            lines.push("checkpoint_every = 2.0".into());
        } else {
            lines.push(line.to_string());
        }
    }
    let path = dir.join("base.toml");
    std::fs::write(&path, lines.join("\n")).unwrap();
    path
}

/// The base scenario with `tables` (TOML) appended, as `<name>.toml`.
fn case_scenario(dir: &Path, name: &str, tables: &str) -> PathBuf {
    let base = std::fs::read_to_string(dir.join("base.toml")).unwrap();
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, format!("{base}\n{tables}\n")).unwrap();
    path
}

/// A fault of every kind, from the fork's time on (some ended before the run's).
const FAULTS: [(&str, &str); 8] = [
    (
        "link-delay",
        "kind = \"link-delay\"\nlink = \"control\"\nsteps = 3\nfrom = 4.0\nto = 6.0",
    ),
    (
        "link-loss",
        "kind = \"link-loss\"\nlink = \"state\"\nprobability = 0.2\nseed = 7\nfrom = 4.0",
    ),
    (
        "sensor-stuck",
        "kind = \"sensor-stuck\"\nmeasurement = \"x\"\nfrom = 4.5\nto = 5.0",
    ),
    (
        "sensor-bias",
        "kind = \"sensor-bias\"\nmeasurement = \"x\"\nbias = 0.05\nfrom = 4.0",
    ),
    (
        "sensor-noise",
        "kind = \"sensor-noise\"\nmeasurement = \"dq1\"\nsigma = 0.01\nseed = 3\nfrom = 4.2",
    ),
    (
        "saturation",
        "kind = \"saturation\"\nlimit = 60.0\nfrom = 4.0\nto = 7.0",
    ),
    (
        "drive-loss",
        "kind = \"drive-loss\"\nside = \"left\"\nfrom = 5.0",
    ),
    (
        "joint-limit",
        "kind = \"joint-limit\"\njoint = 1\nlimit = 20.0\nfrom = 4.0",
    ),
];

fn skidsim(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_skidsim"));
    for a in args {
        cmd.arg(a);
    }
    cmd.arg("--quiet").output().expect("run skidsim")
}

fn summary_digest(out: &Path) -> String {
    let text = std::fs::read_to_string(out.join("summary.json")).unwrap();
    let summary: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(summary["completed"], true, "{}", out.display());
    summary["digest"].as_str().unwrap().to_string()
}

fn assert_ok(output: &Output, what: &str) {
    assert!(
        output.status.success(),
        "{what} failed: {}\n{}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
}

/// The digest of a case run from step 0, in-process.
fn from_zero(case: &Path, events: Option<&Path>, out: &Path) -> String {
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"run", &"--in-process", &case];
    args.extend([&"--out" as &dyn AsRef<std::ffi::OsStr>, &out]);
    if let Some(log) = &events {
        args.extend([&"--events" as &dyn AsRef<std::ffi::OsStr>, log]);
    }
    let output = skidsim(&args);
    assert_ok(&output, "the case from step 0");
    summary_digest(out)
}

fn fork(base: &Path, case: &Path, events: Option<&Path>, out: &Path) -> Output {
    fork_with(base, case, events, out, &[])
}

/// [`fork`] with more options.
/// Forks `base` into `out` and checks that it succeeded and printed `says` (how it took its
/// prefix).
fn fork_saying(
    base: &Path,
    case: &Path,
    out: &Path,
    more: &[&dyn AsRef<std::ffi::OsStr>],
    says: &str,
) {
    let output = fork_with(base, case, None, out, more);
    assert_ok(&output, &format!("the fork to {}", out.display()));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains(says), "{stdout}");
}

fn fork_with(
    base: &Path,
    case: &Path,
    events: Option<&Path>,
    out: &Path,
    more: &[&dyn AsRef<std::ffi::OsStr>],
) -> Output {
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![
        &"resume",
        &base,
        &"--at",
        &AT,
        &"--scenario",
        &case,
        &"--out",
        &out,
    ];
    if let Some(log) = &events {
        args.extend([&"--events" as &dyn AsRef<std::ffi::OsStr>, log]);
    }
    args.extend(more);
    skidsim(&args)
}

/// An event log: the base's events, and a terrain change at 5 s (step 5000).
fn terrain_log(dir: &Path, base: &Path) -> PathBuf {
    let scenario = skidsim_scenario::load(base).unwrap();
    let mut events = scenario.events.clone();
    events.push(ScheduledEvent {
        step: 5000,
        event: Event::Terrain(Friction { a1: 0.5, a2: 0.3 }),
    });
    let path = dir.join("terrain-events.json");
    std::fs::write(&path, serde_json::to_string(&events).unwrap()).unwrap();
    path
}

/// The base scenario in `dir` and its in-process run, with its checkpoints kept, in
/// `dir/base-run`.
fn in_process_base_run(dir: &Path) -> (PathBuf, PathBuf) {
    let base = base_scenario(dir);
    let base_out = dir.join("base-run");
    let output = skidsim(&[
        &"run",
        &"--in-process",
        &base,
        &"--out",
        &base_out,
        &"--keep-checkpoints",
    ]);
    assert_ok(&output, "the base run");
    (base, base_out)
}

#[test]
fn in_process_forks_equal_the_cases_run_from_zero() {
    let dir = TempDir::new().unwrap();
    let d = dir.path();
    let (base, base_out) = in_process_base_run(d);
    let kept = skidsim_protocol::saved::kept_steps(&base_out.join("checkpoints"));
    assert_eq!(kept, [2000, 4000, 6000], "checkpoints at 2, 4 and 6 s");
    for step in kept {
        let state = base_out.join(format!("checkpoints/step-{step}.recorder"));
        assert!(
            state.is_file(),
            "the recorder's state beside the checkpoint"
        );
    }

    let mut cases: Vec<(String, PathBuf, Option<PathBuf>)> = FAULTS
        .iter()
        .map(|(name, table)| {
            let case = case_scenario(d, name, &format!("[[faults]]\n{table}"));
            (name.to_string(), case, None)
        })
        .collect();
    // The base's terrain change (at 40 s, after its end) moved to 5 s.
    let terrain = d.join("terrain.toml");
    let text = std::fs::read_to_string(&base).unwrap();
    assert!(
        text.contains("from = 40.0"),
        "the base has a terrain change at 40 s"
    );
    std::fs::write(&terrain, text.replace("from = 40.0", "from = 5.0")).unwrap();
    cases.push(("terrain".into(), terrain, None));
    cases.push((
        "injected-terrain".into(),
        base.clone(),
        Some(terrain_log(d, &base)),
    ));

    let base_digest = summary_digest(&base_out);
    for (name, case, events) in &cases {
        let expected = from_zero(case, events.as_deref(), &d.join(format!("{name}-zero")));
        assert_ne!(
            expected, base_digest,
            "{name}: the case must differ from the base"
        );
        let out = d.join(format!("{name}-fork"));
        let output = fork(&base_out, case, events.as_deref(), &out);
        assert_ok(&output, name);
        let stdout = String::from_utf8_lossy(&output.stdout);
        assert!(
            stdout.contains("at its checkpoint of step 4000"),
            "{name}: {stdout}"
        );
        // The default formats have run.mcap, which is written from every row.
        assert!(
            stdout.contains("read back from") && stdout.contains("run.mcap is written from"),
            "{name}: {stdout}"
        );
        assert_eq!(
            summary_digest(&out),
            expected,
            "{name}: fork against from step 0"
        );
    }
}

/// The summary without what differs between two runs of the same case: the times.
fn outcome(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("summary.json")).unwrap();
    let mut summary: serde_json::Value = serde_json::from_str(&text).unwrap();
    for timing in [
        "steps_per_second",
        "simulation_seconds",
        "loop_seconds",
        "wall_seconds",
    ] {
        assert!(summary.as_object_mut().unwrap().remove(timing).is_some());
    }
    summary
}

fn same_file(a: &Path, b: &Path) {
    let (x, y) = (std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
    assert!(x == y, "{} and {} differ", a.display(), b.display());
}

/// A fork that writes files its base has (Parquet, CSV) goes on from the base's recorder state
/// and copies the rows before its checkpoint: its summary, digest, sample files and plots are
/// those of the case run from step 0, byte for byte; a damaged recorder state is refused.
#[test]
fn a_fork_resumes_its_bases_recorder_and_copies_its_files() {
    let dir = TempDir::new().unwrap();
    let d = dir.path();
    let base = base_scenario(d);
    let base_out = d.join("base-run");
    let formats: [&dyn AsRef<std::ffi::OsStr>; 2] = [&"--formats", &"csv,parquet"];
    let output = skidsim(&[
        &"run",
        &"--in-process",
        &base,
        &"--out",
        &base_out,
        &"--keep-checkpoints",
        formats[0],
        formats[1],
    ]);
    assert_ok(&output, "the base run");
    let (name, table) = FAULTS[1];
    let case = case_scenario(d, name, &format!("[[faults]]\n{table}"));
    let zero = d.join("zero");
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> =
        vec![&"run", &"--in-process", &case, &"--out", &zero];
    args.extend(formats);
    assert_ok(&skidsim(&args), "the case from step 0");

    let out = d.join("fork");
    fork_saying(
        &base_out,
        &case,
        &out,
        &formats,
        "the base's recorder state, and the rows of its sample files copied",
    );
    assert_eq!(outcome(&out), outcome(&zero));
    assert_ne!(summary_digest(&out), summary_digest(&base_out));
    for file in [
        "samples.csv",
        "samples.parquet",
        "path.png",
        "platform_errors.png",
        "arm_errors.png",
        "torques.png",
    ] {
        same_file(&out.join(file), &zero.join(file));
    }

    // Reading the rows back gives the same outcome, for a base without recorder states.
    let states = base_out.join("checkpoints/step-4000.recorder");
    let saved = std::fs::read(&states).unwrap();
    std::fs::remove_file(&states).unwrap();
    let read_back = d.join("fork-read-back");
    fork_saying(
        &base_out,
        &case,
        &read_back,
        &formats,
        "the base kept no recorder state at that step",
    );
    assert_eq!(outcome(&read_back), outcome(&zero));

    // A damaged state is refused, not read around.
    let mut damaged = saved;
    let middle = damaged.len() / 2;
    damaged[middle] ^= 0x10;
    std::fs::write(&states, &damaged).unwrap();
    let output = fork_with(&base_out, &case, None, &d.join("fork-damaged"), &formats);
    assert_eq!(
        output.status.code(),
        Some(2),
        "a damaged file is a bad input"
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("step-4000.recorder") && stderr.contains("checksum does not match"),
        "{stderr}"
    );
    assert!(!d.join("fork-damaged/summary.json").exists());
}

#[test]
fn a_distributed_fork_equals_the_case_run_from_zero() {
    let dir = TempDir::new().unwrap();
    let d = dir.path();
    let base = base_scenario(d);
    let base_out = d.join("base-run");
    // The checkpoint the forks start from, and no other (the time-master's --keep-steps).
    let keep = format!("--keep-checkpoints={AT}");
    let done = finish(start_run(&base, &base_out, &[keep.as_str()]), &base_out);
    assert!(done.status.success(), "base run: {}", done.stderr);
    assert_eq!(done.summary["mode"], "distributed");
    let checkpoints = base_out.join("checkpoints");
    assert_eq!(skidsim_protocol::saved::kept_steps(&checkpoints), [4000]);
    assert!(checkpoints.join("step-4000.recorder").is_file());
    let base_digest = digest(&done);

    let (name, table) = FAULTS[1];
    let case = case_scenario(d, name, &format!("[[faults]]\n{table}"));
    let log = terrain_log(d, &base);
    for (what, case, events) in [
        ("link-loss", case.as_path(), None),
        ("injected terrain", base.as_path(), Some(log.as_path())),
    ] {
        let zero_out = d.join(format!("{}-zero", what.replace(' ', "-")));
        let expected = from_zero(case, events, &zero_out);
        assert_ne!(
            expected, base_digest,
            "{what}: the case must differ from the base"
        );
        let out = d.join(format!("{}-fork", what.replace(' ', "-")));
        let run_id = format!("fork-{}", what.replace(' ', "-"));
        let output = fork_with(&base_out, case, events, &out, &[&"--run-id", &run_id]);
        assert_ok(&output, what);
        let stdout = String::from_utf8_lossy(&output.stdout);
        assert!(
            stdout.contains(&format!("run {run_id}: forked from run")),
            "{what}: {stdout}"
        );
        assert_eq!(
            summary_digest(&out),
            expected,
            "{what}: fork against from step 0"
        );
    }
}

#[test]
fn a_base_keeps_the_checkpoints_it_is_told_to_and_refuses_a_time_that_is_none() {
    let dir = TempDir::new().unwrap();
    let d = dir.path();
    let base = base_scenario(d);
    let out = d.join("some");
    let output = skidsim(&[
        &"run",
        &"--in-process",
        &base,
        &"--out",
        &out,
        &"--keep-checkpoints=6,2",
    ]);
    assert_ok(&output, "a base keeping two checkpoints");
    let entries = |dir: &Path| {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        names
    };
    assert_eq!(
        entries(&out.join("checkpoints")),
        [
            "step-2000.bin",
            "step-2000.recorder",
            "step-6000.bin",
            "step-6000.recorder"
        ]
    );
    for (times, needle) in [
        ("5", "--keep-checkpoints=5: not a checkpoint of the scenario, which has one every 2 s from 2 s to 6 s"),
        ("8", "--keep-checkpoints=8: not a checkpoint"),
        ("2,x", "invalid value 'x'"),
    ] {
        let bad = d.join(format!("bad-{times}"));
        let output = skidsim(&[
            &"run",
            &"--in-process",
            &base,
            &"--out",
            &bad,
            &format!("--keep-checkpoints={times}"),
        ]);
        assert_eq!(output.status.code(), Some(2), "{times}");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(stderr.contains(needle), "expected `{needle}` in: {stderr}");
        assert!(!bad.join("summary.json").exists(), "{times}: nothing ran");
    }
}

#[test]
fn a_case_that_is_not_the_base_before_the_fork_is_refused() {
    let dir = TempDir::new().unwrap();
    let d = dir.path();
    let (base, base_out) = in_process_base_run(d);

    let early = case_scenario(
        d,
        "early",
        "[[faults]]\nkind = \"sensor-bias\"\nmeasurement = \"x\"\nbias = 0.05\nfrom = 3.0",
    );
    let other_gains = d.join("gains.toml");
    let text = std::fs::read_to_string(&base).unwrap();
    std::fs::write(&other_gains, text.replace("k1 = 10.0", "k1 = 12.0")).unwrap();
    let plain = d.join("plain-run");
    assert_ok(
        &skidsim(&[&"run", &"--in-process", &base, &"--out", &plain]),
        "a run without kept checkpoints",
    );

    let refused = |output: Output, needle: &str| {
        assert_eq!(output.status.code(), Some(1), "{needle}");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(stderr.contains(needle), "expected `{needle}` in: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    };
    refused(
        fork(&base_out, &early, None, &d.join("f1")),
        "their events differ before step 4000",
    );
    refused(
        fork(&base_out, &other_gains, None, &d.join("f2")),
        "the scenarios differ in controller.k1 (10.0 in A, 12.0 in B)",
    );
    refused(
        skidsim(&[&"resume", &base_out, &"--at", &"5", &"--out", &d.join("f3")]),
        "no checkpoint of step 5000 (t = 5 s)",
    );
    refused(
        skidsim(&[&"resume", &plain, &"--at", &AT, &"--out", &d.join("f4")]),
        "kept: none",
    );
    refused(
        skidsim(&[&"resume", &base_out, &"--at", &AT, &"--out", &base_out]),
        "holds a run already",
    );
    refused(
        fork_with(&base_out, &base, None, &d.join("f5"), &[&"--run-id", &"f5"]),
        "is an in-process run, so its fork is one too",
    );
    let usage = skidsim(&[&"resume", &base_out, &"--at", &AT]);
    assert_eq!(
        usage.status.code(),
        Some(2),
        "--at without --out is bad usage"
    );
}
