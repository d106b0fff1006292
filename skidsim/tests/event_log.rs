//! A replayed event log (`skidsim run --events`) is checked like a scenario's events: a value out
//! of range, NaN written as a string or an infinity is refused before anything runs, with the
//! event's index and step, the field, the value and the allowed range.

use std::path::Path;
use std::process::Command;

use tempfile::TempDir;

fn run_with_log(dir: &Path, log: &str) -> (Option<i32>, String) {
    let path = dir.join("events.json");
    std::fs::write(&path, log).unwrap();
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_skidsim"))
        .arg("run")
        .arg("--in-process")
        .arg(&scenario)
        .arg("--events")
        .arg(&path)
        .arg("--out")
        .arg(dir.join("out"))
        .arg("--quiet")
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn an_event_log_with_values_out_of_range_is_refused_naming_event_field_value_and_range() {
    let dir = TempDir::new().unwrap();
    for (log, says) in [
        (
            r#"[{"step": 0, "event": {"Terrain": {"a1": 0.9, "a2": 0.1}}},
                {"step": 40000, "event": {"Disturbance": [0.0, 2.5e5, 0.0]}}]"#,
            &[
                "events[1] (step 40000)",
                "force[1] = 250000 is out of range: allowed [-100000, 100000]",
            ][..],
        ),
        (
            r#"[{"step": 5, "event": {"Terrain": {"a1": -0.5, "a2": 0.1}}}]"#,
            &[
                "events[0] (step 5)",
                "a1 = -0.5 is out of range: allowed [0, 5]",
            ],
        ),
        (
            r#"[{"step": 5, "event": {"Noise": {"channel": "eta1", "spec": {"sigma": 1e300, "seed": 1}}}}]"#,
            &[
                "events[0] (step 5)",
                "sigma = 1",
                "is out of range: allowed [0, 10]",
            ],
        ),
        (
            r#"[{"step": 5, "event": {"Terrain": {"a1": NaN, "a2": 0.1}}}]"#,
            &["is not a JSON list of events"],
        ),
    ] {
        let (code, stderr) = run_with_log(dir.path(), log);
        assert_eq!(code, Some(2), "{log}: {stderr}");
        for s in says {
            assert!(stderr.contains(s), "{log}: {stderr:?} lacks {s:?}");
        }
        assert!(
            !dir.path().join("out/summary.json").exists(),
            "a refused log ran anyway"
        );
    }
}
