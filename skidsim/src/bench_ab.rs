//! `skidsim bench --against OTHER`: this build against another one in one sitting. The machine
//! changes speed within seconds (docs/speed.md), so two builds are compared only by single
//! benches alternated between them, each build with its own services: pair i runs this build
//! first when i is odd and the other first when i is even (A B, B A, ...), so that a drift of
//! the machine weighs on both alike.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

use anyhow::{bail, Context};

use crate::bench::tempfile_dir;
use crate::cli::BenchArgs;

/// What the A/B mode reads of one bench's `--json` figures (keys that every build's bench
/// writes, the older ones included).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Single {
    steps_per_second: f64,
    rtt_us: f64,
    ratio: f64,
}

impl Single {
    fn from_json(text: &str) -> anyhow::Result<Single> {
        let v: serde_json::Value = serde_json::from_str(text)?;
        let number = |key: &str| {
            v.get(key)
                .and_then(serde_json::Value::as_f64)
                .with_context(|| format!("no number `{key}` in the bench's figures"))
        };
        if v.get("digests_match").and_then(serde_json::Value::as_bool) != Some(true) {
            bail!("the distributed digest differs from the in-process one");
        }
        Ok(Single {
            steps_per_second: number("distributed_steps_per_second")?,
            rtt_us: number("zenoh_rtt_us")?,
            ratio: number("ratio_to_rtt_bound")?,
        })
    }
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    }
}

/// The arguments of one single bench of either build: this invocation's, with one distributed
/// run.
fn single_args(args: &BenchArgs, json: &Path) -> Vec<String> {
    let mut out: Vec<String> = vec![
        "bench".into(),
        "--scenario".into(),
        args.scenario.display().to_string(),
        "--round-trips".into(),
        args.round_trips.to_string(),
        "--repeat".into(),
        "1".into(),
        "--json".into(),
        json.display().to_string(),
    ];
    let p = &args.placement;
    if p.no_pin {
        out.push("--no-pin".into());
    } else {
        out.extend(["--cpu".into(), p.cpu.to_string()]);
        if let Some(aux) = p.aux_cpu {
            out.extend(["--aux-cpu".into(), aux.to_string()]);
        }
    }
    if p.lowlatency {
        out.push("--lowlatency".into());
    }
    if args.secure {
        out.push("--secure".into());
    }
    out
}

fn run_single(binary: &Path, args: &BenchArgs, json: &Path) -> anyhow::Result<Single> {
    let output = Command::new(binary)
        .args(single_args(args, json))
        .output()
        .with_context(|| format!("cannot start {}", binary.display()))?;
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        bail!(
            "{} bench failed ({}): {}",
            binary.display(),
            output.status,
            stderr.trim()
        );
    }
    let text = std::fs::read_to_string(json)
        .with_context(|| format!("cannot read the figures of {}", binary.display()))?;
    Single::from_json(&text).with_context(|| format!("the figures of {}", binary.display()))
}

fn compare(args: &BenchArgs, other: &Path) -> anyhow::Result<()> {
    let this = std::env::current_exe().context("cannot find this skidsim binary")?;
    if !other.is_file() {
        bail!(
            "--against {}: no such file (give the other build's skidsim binary; its services \
             beside it)",
            other.display()
        );
    }
    let dir = tempfile_dir()?;
    let result = alternate(args, this, other, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn alternate(args: &BenchArgs, this: PathBuf, other: &Path, dir: &Path) -> anyhow::Result<()> {
    let builds: [(&str, PathBuf); 2] = [("this", this), ("other", other.to_path_buf())];
    let mut figures: [Vec<Single>; 2] = [Vec::new(), Vec::new()];
    for pair in 1..=args.pairs {
        let order = if pair % 2 == 1 { [0, 1] } else { [1, 0] };
        for b in order {
            let (name, binary) = &builds[b];
            let json = dir.join(format!("{name}-{pair}.json"));
            let single = run_single(binary, args, &json)?;
            println!(
                "pair {pair} {name:<5} {:>8.0} steps/s  round trip {:>6.1} us  ratio to the bound {:.3}",
                single.steps_per_second, single.rtt_us, single.ratio
            );
            figures[b].push(single);
        }
    }
    for (b, (name, binary)) in builds.iter().enumerate() {
        let runs = &figures[b];
        println!(
            "{name:<5} {}: median {:.0} steps/s, median ratio to the bound {:.3}",
            binary.display(),
            median(runs.iter().map(|s| s.steps_per_second).collect()),
            median(runs.iter().map(|s| s.ratio).collect())
        );
    }
    let per_pair: Vec<f64> = figures[0]
        .iter()
        .zip(&figures[1])
        .map(|(a, b)| a.steps_per_second / b.steps_per_second)
        .collect();
    let listed = per_pair
        .iter()
        .map(|r| format!("{r:.3}"))
        .collect::<Vec<_>>()
        .join(", ");
    println!(
        "this / other, steps/s of each pair: {listed} (median {:.3})",
        median(per_pair)
    );
    Ok(())
}

/// `skidsim bench --against OTHER --pairs N`.
pub fn bench_against(args: &BenchArgs, other: &Path) -> ExitCode {
    match compare(args, other) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bench_s_figures_are_read_and_a_digest_mismatch_is_refused() {
        let ok = r#"{"distributed_steps_per_second": 11530.0, "zenoh_rtt_us": 73.3,
                     "ratio_to_rtt_bound": 0.845, "digests_match": true, "runs": []}"#;
        assert_eq!(
            Single::from_json(ok).unwrap(),
            Single {
                steps_per_second: 11530.0,
                rtt_us: 73.3,
                ratio: 0.845
            }
        );
        let bad = ok.replace("true", "false");
        assert!(Single::from_json(&bad)
            .unwrap_err()
            .to_string()
            .contains("digest"));
        let missing = r#"{"digests_match": true}"#;
        assert!(Single::from_json(missing)
            .unwrap_err()
            .to_string()
            .contains("distributed_steps_per_second"));
    }

    #[test]
    fn the_median_of_an_even_count_is_the_mean_of_the_middle_two() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 3.0, 2.0]), 2.5);
    }
}
