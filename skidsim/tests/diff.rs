//! `skidsim diff A B` through the built binary, on short in-process runs: identical runs, runs
//! that part at a known step (a sensor fault), and bad input (a missing file, different
//! scenarios, a truncated file, a wrong header, bad rows, another row stride).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use serde_json::Value;
use skidsim_model::sample::Sample;
use tempfile::TempDir;

/// 2 s of the paper's run (2 000 steps of 1 ms), its segments and terrain change moved inside,
/// with a checkpoint every 0.5 s.
const STEPS: u64 = 2000;
/// The sensor fault of [`faulted`] starts here: step 1 250.
const FAULT_FROM: f64 = 1.25;

fn short_text() -> String {
    let text = std::fs::read_to_string(common::scenario("paper.toml")).unwrap();
    let lines: Vec<String> = text
        .lines()
        .map(|l| match l {
            l if l.starts_with("duration = ") => "duration = 2.0".into(),
            l if l.starts_with("substeps = ") => format!("{l}\ncheckpoint_every = 0.5"),
            "from = 30.0" => "from = 0.8".into(),
            "from = 61.5" => "from = 1.2".into(),
            "from = 40.0" => "from = 1.5".into(),
            l => l.to_string(),
        })
        .collect();
    let text = lines.join("\n") + "\n";
    assert!(text.contains("from = 0.8") && text.contains("from = 1.5"));
    text
}

/// The short scenario with one line replaced (it must be there).
fn with_line(from: &str, to: &str) -> String {
    let text = short_text();
    assert!(text.lines().any(|l| l == from), "`{from}` in the scenario");
    text.lines()
        .map(|l| if l == from { to } else { l })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The short scenario with a bias on the measured heading from [`FAULT_FROM`] on.
fn faulted() -> String {
    format!(
        "{}\n[[faults]]\nkind = \"sensor-bias\"\nmeasurement = \"theta\"\nbias = 0.05\nfrom = \
         {FAULT_FROM}\n",
        short_text()
    )
}

fn skidsim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_skidsim"))
        .args(args)
        .output()
        .expect("run the skidsim binary")
}

/// Runs scenario text in-process into `dir/name` (the scenario file is `dir/name.toml`).
fn run(dir: &Path, name: &str, text: &str, extra: &[&str]) -> PathBuf {
    let scenario = dir.join(format!("{name}.toml"));
    std::fs::write(&scenario, text).unwrap();
    let out = dir.join(name);
    let mut args = vec!["run", "--in-process", "--quiet", scenario.to_str().unwrap()];
    args.extend(["--out", out.to_str().unwrap()]);
    args.extend(extra);
    let output = skidsim(&args);
    assert!(
        output.status.success(),
        "skidsim run failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    out
}

/// The undisturbed short run, shared by the tests.
fn base() -> &'static Path {
    static BASE: OnceLock<(TempDir, PathBuf)> = OnceLock::new();
    let (_, out) = BASE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let out = run(dir.path(), "base", &short_text(), &[]);
        (dir, out)
    });
    out
}

struct Diff {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

fn diff(a: &Path, b: &Path, extra: &[&str]) -> Diff {
    let mut args = vec!["diff", a.to_str().unwrap(), b.to_str().unwrap()];
    args.extend(extra);
    let output = skidsim(&args);
    Diff {
        code: output.status.code(),
        stdout: String::from_utf8_lossy(&output.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&output.stderr).into_owned(),
    }
}

/// Asserts a refusal: exit code 2, nothing on stdout, each of `words` in the message.
fn assert_refused(d: &Diff, words: &[&str]) {
    assert_eq!(d.code, Some(2), "{}{}", d.stdout, d.stderr);
    assert!(d.stdout.is_empty(), "stdout: {}", d.stdout);
    assert!(d.stderr.starts_with("error: "), "{}", d.stderr);
    for word in words {
        assert!(d.stderr.contains(word), "`{word}` not in: {}", d.stderr);
    }
    assert!(!d.stderr.contains("panicked"), "{}", d.stderr);
}

fn json(text: &str) -> Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"))
}

#[test]
fn identical_runs_exit_0() {
    let dir = tempfile::tempdir().unwrap();
    let again = run(dir.path(), "again", &short_text(), &[]);
    // The run keeps the scenario as given.
    assert_eq!(
        std::fs::read_to_string(again.join("scenario.toml")).unwrap(),
        short_text()
    );
    let d = diff(base(), &again, &[]);
    assert_eq!(d.code, Some(0), "{}{}", d.stdout, d.stderr);
    assert_eq!(d.stdout, format!("identical: {STEPS} rows\n"));

    let d = diff(base(), &again, &["--json", "-"]);
    assert_eq!(d.code, Some(0), "{}", d.stderr);
    let report = json(&d.stdout);
    assert_eq!(report["identical"], true);
    assert_eq!(report["rows"], STEPS);
    assert_eq!(report["differing_rows"], 0);
    assert_eq!(report["first"], Value::Null);

    // Bare samples.csv files compare too, with a note that the scenarios are not checked.
    let d = diff(&base().join("samples.csv"), &again.join("samples.csv"), &[]);
    assert_eq!(d.code, Some(0), "{}", d.stderr);
    assert!(
        d.stdout.contains("note: A is a bare samples.csv"),
        "{}",
        d.stdout
    );
    assert!(d.stdout.ends_with(&format!("identical: {STEPS} rows\n")));
}

#[test]
fn a_sensor_fault_parts_the_runs_at_its_step() {
    let dir = tempfile::tempdir().unwrap();
    let biased = run(dir.path(), "biased", &faulted(), &[]);
    let first = (FAULT_FROM / 0.001).round() as u64;
    assert_eq!(first, 1250);

    let d = diff(base(), &biased, &[]);
    assert_eq!(d.code, Some(1), "{}{}", d.stdout, d.stderr);
    assert!(
        d.stdout
            .contains("note: the scenarios differ in their [[faults]] only"),
        "{}",
        d.stdout
    );
    assert!(
        d.stdout
            .contains("first difference at step 1250 (t = 1.25 s, line 1252)"),
        "{}",
        d.stdout
    );
    assert!(
        d.stdout
            .contains("resume from the checkpoint at t = 1 s (step 1000)"),
        "{}",
        d.stdout
    );
    assert!(
        d.stdout
            .contains(&format!("differing rows: {} of {STEPS}", STEPS - first)),
        "{}",
        d.stdout
    );

    let json_file = dir.path().join("diff.json");
    let d = diff(base(), &biased, &["--json", json_file.to_str().unwrap()]);
    assert_eq!(d.code, Some(1), "{}", d.stderr);
    let report = json(&std::fs::read_to_string(&json_file).unwrap());
    assert_eq!(report["identical"], false);
    assert_eq!(report["first"]["step"], first);
    assert_eq!(report["first"]["line"], first + 2);
    assert_eq!(report["checkpoint"]["step"], 1000);
    assert_eq!(report["checkpoint"]["t"], 1.0);
    assert_eq!(report["differing_rows"], STEPS - first);
    let columns = report["first"]["columns"].as_array().unwrap();
    let theta = columns
        .iter()
        .find(|c| c["column"] == "theta_meas")
        .unwrap_or_else(|| panic!("theta_meas differs first: {columns:?}"));
    let bias = theta["b"].as_f64().unwrap() - theta["a"].as_f64().unwrap();
    assert!((bias - 0.05).abs() < 1e-12, "{theta}");
    assert!((theta["abs"].as_f64().unwrap() - 0.05).abs() < 1e-12);
    // The true heading is untouched at the fault's first step: only what follows from the
    // measurement differs.
    assert!(
        !columns.iter().any(|c| c["column"] == "theta"),
        "{columns:?}"
    );
    let largest = report["columns"].as_array().unwrap();
    assert!(largest.iter().any(|c| c["column"] == "theta_meas"));
    for c in largest {
        assert!(c["step"].as_u64().unwrap() >= first, "{c}");
        assert!(c["rows"].as_u64().unwrap() <= STEPS - first, "{c}");
    }
}

#[test]
fn a_missing_file_or_folder_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-run");
    let d = diff(base(), &missing, &[]);
    assert_refused(
        &d,
        &["B: no such file or folder", missing.to_str().unwrap()],
    );
    let d = diff(&missing, base(), &["--json", "-"]);
    assert_eq!(d.code, Some(2));
    assert!(
        json(&d.stdout)["error"]
            .as_str()
            .unwrap()
            .contains("A: no such file or folder"),
        "{}",
        d.stdout
    );
    let d = diff(base(), dir.path(), &[]);
    assert_refused(
        &d,
        &["holds neither a complete samples.parquet nor samples.csv"],
    );
}

#[test]
fn runs_of_different_scenarios_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let coarse = run(
        dir.path(),
        "coarse",
        &with_line("dt = 0.001         # s, control period", "dt = 0.002"),
        &[],
    );
    let d = diff(base(), &coarse, &[]);
    assert_refused(
        &d,
        &[
            "are runs of different scenarios",
            "dt (0.001 in A, 0.002 in B)",
            "only their [[faults]] may differ",
        ],
    );
    let gains = run(
        dir.path(),
        "gains",
        &with_line("k1 = 10.0", "k1 = 12.0"),
        &[],
    );
    let d = diff(base(), &gains, &[]);
    assert_refused(&d, &["controller.k1 (10.0 in A, 12.0 in B)"]);
}

/// A copy of the base run's samples.csv, its text changed by `edit`.
fn edited_csv(dir: &Path, name: &str, edit: impl Fn(String) -> String) -> PathBuf {
    let text = std::fs::read_to_string(base().join("samples.csv")).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, edit(text)).unwrap();
    path
}

/// The first `n` lines (with their line ends).
fn first_lines(text: &str, n: usize) -> String {
    text.split_inclusive('\n').take(n).collect()
}

#[test]
fn a_truncated_csv_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    // Cut mid-row: 1 000 whole lines and half of the next.
    let cut = edited_csv(dir.path(), "cut.csv", |text| {
        let whole = first_lines(&text, 1001);
        let next = text[whole.len()..].split_inclusive('\n').next().unwrap();
        whole.clone() + &next[..next.len() / 2]
    });
    let d = diff(base(), &cut, &[]);
    assert_refused(
        &d,
        &["cut.csv is truncated: its last line (line 1002) is cut mid-row"],
    );

    // Cut at a line end: the shorter file ends first.
    let short = edited_csv(dir.path(), "short.csv", |text| first_lines(&text, 1001));
    let d = diff(&short, base(), &[]);
    assert_refused(&d, &["A (", "short.csv) ends first, after step 999"]);

    // In a run's folder, against its summary.json.
    let folder = dir.path().join("folder");
    std::fs::create_dir(&folder).unwrap();
    for file in ["summary.json", "scenario.toml"] {
        std::fs::copy(base().join(file), folder.join(file)).unwrap();
    }
    std::fs::copy(&short, folder.join("samples.csv")).unwrap();
    let d = diff(base(), &folder, &[]);
    assert_refused(&d, &["is truncated: it has 1000 rows where", "says 2000"]);
}

#[test]
fn a_csv_with_a_wrong_header_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let i = Sample::COLUMNS
        .iter()
        .position(|c| *c == "theta_meas")
        .unwrap();
    let renamed = edited_csv(dir.path(), "renamed.csv", |text| {
        text.replacen("theta_meas", "heading_meas", 1)
    });
    let d = diff(base(), &renamed, &[]);
    assert_refused(
        &d,
        &[
            "renamed.csv: not a samples.csv of skidsim",
            &format!(
                "field {} is `heading_meas` where `theta_meas` was expected",
                i + 1
            ),
        ],
    );
    let no_header = edited_csv(dir.path(), "no-header.csv", |text| {
        text.split_once('\n').unwrap().1.to_string()
    });
    let d = diff(&no_header, base(), &[]);
    assert_refused(&d, &["no-header.csv: not a samples.csv of skidsim"]);
}

/// The text with line `n` (1-based, with its line end) replaced by `f` of it.
fn edit_line(text: &str, n: usize, f: impl Fn(&str) -> String) -> String {
    text.split_inclusive('\n')
        .enumerate()
        .map(|(i, l)| if i + 1 == n { f(l) } else { l.to_string() })
        .collect()
}

#[test]
fn bad_rows_and_another_stride_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    // Line 11 is the row of step 9.
    let not_a_number = edited_csv(dir.path(), "nan.csv", |text| {
        edit_line(&text, 11, |l| {
            let mut fields: Vec<&str> = l.split(',').collect();
            fields[1] = "abc";
            fields.join(",")
        })
    });
    let d = diff(base(), &not_a_number, &[]);
    assert_refused(&d, &["nan.csv line 11: `abc` in column x is not a number"]);

    let missing_row = edited_csv(dir.path(), "gap.csv", |text| {
        edit_line(&text, 11, |_| String::new())
    });
    let d = diff(base(), &missing_row, &[]);
    assert_refused(
        &d,
        &["gap.csv line 11: the row of step 10 where step 9 was expected"],
    );

    let sparse = run(dir.path(), "sparse", &short_text(), &["--every", "10"]);
    let d = diff(base(), &sparse, &[]);
    assert_refused(
        &d,
        &[
            "the runs keep different rows: A every step",
            "B every 10 steps",
        ],
    );
}
