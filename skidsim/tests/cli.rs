//! `skidsim run --in-process` through the built binary: the output contract (samples.csv,
//! summary.json, plots), the digest against the in-process runner, and bad scenario files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use serde_json::Value;
use skidsim_model::runner::InProcessRun;
use skidsim_model::sample::{RunDigest, Sample};
use tempfile::TempDir;

/// 2 s of the paper's run (2 000 steps) with its three segments and terrain change moved inside.
const SHORT_STEPS: usize = 2000;

fn paper_text() -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml");
    std::fs::read_to_string(path).expect("scenarios/paper.toml")
}

/// Replaces one line that starts with `from`; the scenario must contain it exactly once.
fn replace_line(text: &str, from: &str, to: &str) -> String {
    assert_eq!(
        text.lines().filter(|l| l.starts_with(from)).count(),
        1,
        "`{from}` in scenarios/paper.toml"
    );
    text.lines()
        .map(|l| if l.starts_with(from) { to } else { l })
        .collect::<Vec<_>>()
        .join("\n")
}

fn short_text() -> String {
    [
        ("duration = ", "duration = 2.0"),
        ("from = 30.0", "from = 0.8"),
        ("from = 61.5", "from = 1.2"),
        ("from = 40.0", "from = 1.5"),
    ]
    .iter()
    .fold(paper_text(), |text, (from, to)| {
        replace_line(&text, from, to)
    })
}

fn write_scenario(dir: &Path, text: &str) -> PathBuf {
    let path = dir.join("scenario.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn skidsim(args: &[&str], envs: &[(&str, &str)]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_skidsim"));
    command.args(args);
    for (k, v) in envs {
        command.env(k, v);
    }
    command.output().expect("run the skidsim binary")
}

/// Runs the scenario file into `dir/out` and returns the output directory.
fn run_in_process(scenario: &Path, dir: &Path, extra: &[&str], envs: &[(&str, &str)]) -> PathBuf {
    let out = dir.join("out");
    let mut args = vec!["run", "--in-process", "--quiet"];
    args.extend([scenario.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    args.extend(extra);
    let output = skidsim(&args, envs);
    assert!(
        output.status.success(),
        "skidsim failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    out
}

struct Run {
    _dir: TempDir,
    scenario: PathBuf,
    out: PathBuf,
}

/// One full-rate run of the short scenario, shared by the tests that only read its output.
fn short_run() -> &'static Run {
    static RUN: OnceLock<Run> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let scenario = write_scenario(dir.path(), &short_text());
        let out = run_in_process(&scenario, dir.path(), &[], &[]);
        Run {
            _dir: dir,
            scenario,
            out,
        }
    })
}

fn digest_of(scenario: &Path) -> String {
    let scenario = skidsim_scenario::load(scenario).unwrap();
    let mut digest = RunDigest::new();
    InProcessRun::new(&scenario)
        .run_to_end(|s| digest.add(s))
        .unwrap();
    digest.hex()
}

fn summary(out: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

fn csv_rows(out: &Path) -> (String, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(out.join("samples.csv")).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().to_string();
    let rows = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    (header, rows)
}

#[test]
fn samples_csv_has_the_columns_and_a_row_per_step() {
    let (header, rows) = csv_rows(&short_run().out);
    let mut expected: Vec<&str> = Sample::COLUMNS.to_vec();
    expected.push("step");
    assert_eq!(header, expected.join(","));
    assert!(header.starts_with("t,x,y,theta,"));
    assert_eq!(rows.len(), SHORT_STEPS);
    for (k, row) in rows.iter().enumerate() {
        assert_eq!(row.len(), expected.len(), "row {k}");
        assert_eq!(row.last().unwrap(), &k.to_string());
    }
}

#[test]
fn samples_csv_values_parse_back_to_the_runner_samples_bit_for_bit() {
    let run = short_run();
    let scenario = skidsim_scenario::load(&run.scenario).unwrap();
    let mut samples = Vec::new();
    InProcessRun::new(&scenario)
        .run_to_end(|s| samples.push(s.values()))
        .unwrap();
    let (_, rows) = csv_rows(&run.out);
    assert_eq!(rows.len(), samples.len());
    for (k, (row, values)) in rows.iter().zip(&samples).enumerate() {
        for (text, v) in row.iter().zip(values) {
            let parsed: f64 = text.parse().unwrap();
            assert_eq!(parsed.to_bits(), v.to_bits(), "step {k}: {text} vs {v:?}");
        }
    }
}

#[test]
fn summary_json_holds_the_contract_keys_and_the_runner_digest() {
    let run = short_run();
    let s = summary(&run.out);
    assert_eq!(s["digest"].as_str().unwrap(), digest_of(&run.scenario));
    assert_eq!(s["digest"].as_str().unwrap().len(), 64);
    assert_eq!(s["steps"].as_u64().unwrap(), SHORT_STEPS as u64);
    assert!(s["steps_per_second"].as_f64().unwrap() > 0.0);
    assert_eq!(s["completed"], Value::Bool(true));
    assert_eq!(s["error"], Value::Null);
    assert_eq!(s["scenario"], "paper");
    assert!(s["wall_seconds"].as_f64().unwrap() > 0.0);
}

#[test]
fn summary_json_reports_segments_peaks_and_the_robustness_warning() {
    let s = summary(&short_run().out);
    let segments = s["segments"].as_array().unwrap();
    let samples: Vec<u64> = segments
        .iter()
        .map(|g| g["samples"].as_u64().unwrap())
        .collect();
    assert_eq!(samples, [800, 400, 800]);
    for g in segments {
        for e in ["e_x", "e_y", "e_theta", "e_q1", "e_q2"] {
            let (max, rms) = (
                g["max_abs"][e].as_f64().unwrap(),
                g["rms"][e].as_f64().unwrap(),
            );
            assert!(rms >= 0.0 && rms <= max, "{e}: rms {rms}, max {max}");
        }
    }
    // The arm starts 0.2 rad off its reference in both joints.
    let first = &segments[0]["max_abs"];
    assert!((first["e_q1"].as_f64().unwrap() - 0.2).abs() < 1e-12);
    for u in ["u1", "u2", "tau1", "tau2"] {
        assert!(s["peak_abs"][u].as_f64().unwrap() > 1.0, "{u}");
    }
    assert!(s["peak_abs"]["u_v"].as_f64().unwrap() < 1e-9);
    // The paper's K = 10 is far below the bound on the platform rows (docs/model.md §11).
    let r = &s["robustness"];
    assert_eq!(r["satisfied"], Value::Bool(false));
    assert_eq!(r["rows_below"], serde_json::json!([0, 1, 2]));
    assert!(r["warning"]
        .as_str()
        .unwrap()
        .contains("not expected to converge"));
}

#[test]
fn the_printed_summary_warns_when_k_is_below_the_bound_and_not_when_above() {
    let dir = tempfile::tempdir().unwrap();
    let robust = replace_line(
        &short_text(),
        "k = [",
        "k = [2000.0, 2000.0, 2000.0, 10.0, 10.0]",
    );
    for (text, warned) in [(short_text(), true), (robust, false)] {
        let scenario = write_scenario(dir.path(), &text);
        let out = dir.path().join("out");
        let output = skidsim(
            &[
                "run",
                "--in-process",
                scenario.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
            &[],
        );
        assert!(output.status.success());
        let stdout = String::from_utf8(output.stdout).unwrap();
        assert_eq!(stdout.contains("WARNING"), warned, "{stdout}");
        assert!(stdout.contains(summary(&out)["digest"].as_str().unwrap()));
    }
}

/// A PNG signature, an IHDR of the given size, an IEND, and more than a blank image's bytes.
fn assert_png(path: &Path, width: u32, height: u32) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |i: usize| u32::from_be_bytes(bytes[i..i + 4].try_into().unwrap());
    assert_eq!((be(16), be(20)), (width, height), "{}", path.display());
    assert_eq!(&bytes[bytes.len() - 8..bytes.len() - 4], b"IEND");
    assert!(
        bytes.len() > 10_000,
        "{}: {} bytes",
        path.display(),
        bytes.len()
    );
}

const PLOTS: [(&str, u32, u32); 4] = [
    ("path.png", 900, 900),
    ("platform_errors.png", 1200, 450),
    ("arm_errors.png", 1200, 450),
    ("torques.png", 1200, 900),
];

#[test]
fn the_four_plots_are_pngs() {
    for (name, w, h) in PLOTS {
        assert_png(&short_run().out.join(name), w, h);
    }
}

#[test]
fn without_a_font_the_plots_are_drawn_without_text_and_a_warning_says_how_to_get_one() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = write_scenario(dir.path(), &short_text());
    let out = dir.path().join("out");
    let output = skidsim(
        &[
            "run",
            "--in-process",
            scenario.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        &[("SKIDSIM_FONT", "/nonexistent/font.ttf")],
    );
    assert!(output.status.success());
    let stdout = String::from_utf8(output.stdout).unwrap();
    assert!(stdout.contains("SKIDSIM_FONT"), "{stdout}");
    assert!(stdout.contains("fonts-dejavu-core"), "{stdout}");
    let warnings = summary(&out)["warnings"].to_string();
    assert!(warnings.contains("/nonexistent/font.ttf"), "{warnings}");
    for (name, w, h) in PLOTS {
        assert_png(&out.join(name), w, h);
    }
    // Text is what differs: the same run with the font draws more.
    let with_text = std::fs::read(short_run().out.join("arm_errors.png")).unwrap();
    let without = std::fs::read(out.join("arm_errors.png")).unwrap();
    assert_ne!(with_text, without);
}

#[test]
fn every_10_writes_a_tenth_of_the_rows_and_the_same_digest() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = write_scenario(dir.path(), &short_text());
    let out = run_in_process(&scenario, dir.path(), &["--every", "10"], &[]);
    let (header, rows) = csv_rows(&out);
    assert_eq!(header, csv_rows(&short_run().out).0);
    assert_eq!(rows.len(), SHORT_STEPS / 10);
    let steps: Vec<String> = rows.iter().map(|r| r.last().unwrap().clone()).collect();
    let expected: Vec<String> = (0..SHORT_STEPS)
        .step_by(10)
        .map(|k| k.to_string())
        .collect();
    assert_eq!(steps, expected);
    let s = summary(&out);
    assert_eq!(s["digest"], summary(&short_run().out)["digest"]);
    assert_eq!(s["steps"].as_u64().unwrap(), SHORT_STEPS as u64);
    assert_eq!(s["rows"].as_u64().unwrap(), (SHORT_STEPS / 10) as u64);
}

#[test]
fn every_0_is_refused() {
    let output = skidsim(
        &[
            "run",
            "--in-process",
            short_run().scenario.to_str().unwrap(),
            "--every",
            "0",
        ],
        &[],
    );
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("--every"));
}

/// Runs a bad scenario file: exit code 2, nothing written, and stderr says each of `words`.
fn assert_rejected(text: &str, words: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let scenario = write_scenario(dir.path(), text);
    let out = dir.path().join("out");
    let output = skidsim(
        &[
            "run",
            "--in-process",
            scenario.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        &[],
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    for word in words {
        assert!(stderr.contains(word), "`{word}` not in: {stderr}");
    }
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!out.exists());
}

#[test]
fn an_unknown_key_is_rejected_by_name() {
    assert_rejected(
        &format!("colour = \"red\"\n{}", short_text()),
        &["`colour`"],
    );
}

#[test]
fn a_missing_key_is_rejected_by_name() {
    assert_rejected(&replace_line(&short_text(), "dt = ", ""), &["`dt`"]);
}

#[test]
fn an_out_of_range_dt_is_rejected_with_its_range() {
    let text = replace_line(&short_text(), "dt = ", "dt = 0.5");
    assert_rejected(&text, &["`dt`", "0.5", "allowed", "0.1"]);
}

#[test]
fn a_missing_scenario_file_is_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.toml");
    let output = skidsim(&["run", "--in-process", missing.to_str().unwrap()], &[]);
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains(missing.to_str().unwrap()));
}

#[test]
fn a_diverging_run_keeps_its_samples_and_reports_the_error() {
    let dir = tempfile::tempdir().unwrap();
    // A control period of 20 ms with one RK4 substep: the stiff closed loop blows up.
    let text = replace_line(
        &replace_line(&short_text(), "dt = ", "dt = 0.02"),
        "substeps = ",
        "substeps = 1",
    );
    let scenario = write_scenario(dir.path(), &text);
    let out = dir.path().join("out");
    let output = skidsim(
        &[
            "run",
            "--in-process",
            scenario.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        &[],
    );
    assert_eq!(output.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&output.stderr).contains("diverged"));
    let s = summary(&out);
    assert_eq!(s["completed"], Value::Bool(false));
    assert!(s["error"].as_str().unwrap().contains("diverged"));
    let steps = s["steps"].as_u64().unwrap();
    assert!(steps > 0 && steps < 100, "{steps}");
    assert_eq!(csv_rows(&out).1.len() as u64, steps);
    assert_png(&out.join("path.png"), 900, 900);
}

#[test]
fn federates_are_checked_before_any_service_starts() {
    let dir = TempDir::new().unwrap();
    let scenario = write_scenario(dir.path(), &short_text());
    let scenario = scenario.to_str().unwrap();
    let out = dir.path().join("out");
    let out = out.to_str().unwrap();
    for (extra, says) in [
        (&["--federate", "bad/name"][..], "--federate"),
        (
            &["--federate", "fed", "--force-federate", "wind"][..],
            "--force-federate wind: not one of the --federate names",
        ),
        (&["--federate", "plant"][..], "plant"),
    ] {
        let mut args = vec!["run", scenario, "--out", out, "--quiet", "--no-pin"];
        args.extend_from_slice(extra);
        let output = skidsim(&args, &[]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "{extra:?}: {stderr}");
        assert!(stderr.contains(says), "{extra:?}: {stderr}");
        assert!(
            !Path::new(out).join("logs").exists(),
            "{extra:?}: no service was started"
        );
    }
}
