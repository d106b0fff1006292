//! `skidsim bench` through the built binary: one invocation measures the in-process run, the
//! distributed run and the raw Zenoh round trip, and writes figures that agree with each other.

mod common;

use std::process::{Command, Stdio};

use common::{Guard, RUN_TIMEOUT};
use serde_json::Value;
use tempfile::TempDir;

#[test]
fn bench_measures_the_three_and_writes_consistent_figures_of_the_typical_run() {
    let dir = TempDir::new().unwrap();
    let scenario = common::shortened("paper.toml", 2.0, dir.path());
    let json = dir.path().join("bench.json");
    common::service_binary("time-master");
    let child = Command::new(env!("CARGO_BIN_EXE_skidsim"))
        .args([
            "bench",
            "--round-trips",
            "400",
            "--repeat",
            "3",
            "--scenario",
        ])
        .arg(&scenario)
        .arg("--json")
        .arg(&json)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start skidsim bench");
    let mut bench = Guard(child);
    let status = bench.wait_timeout(RUN_TIMEOUT);
    let (stdout, stderr) = bench.take_output();
    assert!(
        status.success(),
        "bench failed: {status}\n{stdout}\n{stderr}"
    );
    assert!(stdout.contains("distributed / bound"), "{stdout}");

    let f: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let num = |key: &str| {
        f[key]
            .as_f64()
            .unwrap_or_else(|| panic!("`{key}` is not a number in {f}"))
    };
    assert_eq!(f["steps"], 2000);
    assert_eq!(f["digests_match"], true, "{f}");
    assert!(num("in_process_steps_per_second") > 0.0);
    assert!(num("distributed_steps_per_second") > 0.0);
    assert!(
        num("message_bytes") > 100.0,
        "a state sample is hundreds of bytes"
    );
    let (mean, median, p99) = (
        num("zenoh_rtt_us"),
        num("zenoh_rtt_median_us"),
        num("zenoh_rtt_p99_us"),
    );
    assert!(0.0 < median && median <= p99, "{f}");
    assert!(mean > 0.0 && mean <= p99 * 100.0, "{f}");
    // The ratios are the distributed rate over the bounds the round trips give.
    let distributed = num("distributed_steps_per_second");
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs();
    assert!(
        close(num("ratio_to_rtt_bound"), distributed * mean * 1e-6),
        "{f}"
    );
    assert!(
        close(
            num("ratio_to_median_rtt_bound"),
            distributed * median * 1e-6
        ),
        "{f}"
    );
    // Three runs, each consistent; the figures are those of the one with the median ratio.
    let runs = f["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 3, "{f}");
    let mut ratios = Vec::new();
    for run in runs {
        let of = |key: &str| run[key].as_f64().expect(key);
        assert_eq!(run["digest_matches"], true, "{run}");
        assert!(close(
            of("ratio_to_rtt_bound"),
            of("distributed_steps_per_second") * of("zenoh_rtt_us") * 1e-6
        ));
        ratios.push(of("ratio_to_rtt_bound"));
    }
    ratios.sort_by(f64::total_cmp);
    assert_eq!(num("ratio_to_rtt_bound"), ratios[1], "{f}");
    assert!(stdout.contains("distributed runs"), "{stdout}");
    assert!(stderr.contains("run 3/3"), "progress of each run: {stderr}");
}

#[test]
fn bench_refuses_no_runs() {
    let out = Command::new(env!("CARGO_BIN_EXE_skidsim"))
        .args(["bench", "--repeat", "0"])
        .output()
        .expect("run skidsim bench");
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--repeat"), "{stderr}");
}
