//! `skidsim bench`: in one invocation, the in-process run, the distributed run and a raw Zenoh
//! round trip of one sample-sized message with the same placement and transport, so their
//! ratio says how close the lockstep comes to the bound the middleware sets (one step costs one
//! plant↔controller round trip).

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use serde::Serialize;
use skidsim_lockstep::network::{free_loopback_port, NetworkOptions};
use skidsim_lockstep::pingpong::{ping, pong as echo};
use skidsim_model::runner::InProcessRun;
use skidsim_model::sample::RunDigest;
use skidsim_model::scenario::Scenario;
use skidsim_protocol::keys::Keys;
use skidsim_protocol::wire::{encode, Data, Header, StateSample, PROTOCOL_VERSION};

use crate::cli::{BenchArgs, PingArgs, PongArgs};
use crate::launch::{Launch, MasterSettings};
use crate::placement::{pin_loop_command, small_zenoh_runtime};
use crate::run_credentials::RunCredentials;
use crate::service_binaries::default_bin_dir;
use crate::supervisor::{run_network, Recorded};

/// The figures `--json` writes: those of the typical distributed run (the median ratio of
/// `runs`), and every run's.
#[derive(Serialize)]
struct Figures {
    scenario: String,
    steps: u64,
    in_process_steps_per_second: f64,
    distributed_steps_per_second: f64,
    /// Mean round trip of a sample-sized message: 1 / the ping-pong's rate, as the distributed
    /// figure is the loop's rate (steps over the loop's time, slow steps included).
    zenoh_rtt_us: f64,
    zenoh_rtt_median_us: f64,
    zenoh_rtt_p99_us: f64,
    message_bytes: usize,
    /// distributed steps/s over 1/RTT (the mean round trip).
    ratio_to_rtt_bound: f64,
    /// distributed steps/s over 1/(the median round trip): the typical round trip, without
    /// the slow ones, so a stricter bound.
    ratio_to_median_rtt_bound: f64,
    /// Every distributed run's digest equals the in-process digest.
    digests_match: bool,
    cpu: Option<usize>,
    lowlatency: bool,
    /// Mutual TLS and access control on the distributed run and the round trip.
    secure: bool,
    /// Each distributed run with the round trips around it, in the order they ran.
    runs: Vec<RunFigures>,
}

/// One distributed run and the round trips measured just before and after it.
#[derive(Clone, Copy, Serialize)]
struct RunFigures {
    distributed_steps_per_second: f64,
    zenoh_rtt_us: f64,
    zenoh_rtt_median_us: f64,
    zenoh_rtt_p99_us: f64,
    ratio_to_rtt_bound: f64,
    ratio_to_median_rtt_bound: f64,
    digest_matches: bool,
}

impl RunFigures {
    fn new(distributed: f64, rtts: &mut [Duration], digest_matches: bool) -> Self {
        rtts.sort();
        let us = |d: Duration| d.as_secs_f64() * 1e6;
        let mean = us(rtts.iter().sum::<Duration>()) / rtts.len() as f64;
        let median = us(rtts[rtts.len() / 2]);
        RunFigures {
            distributed_steps_per_second: distributed,
            zenoh_rtt_us: mean,
            zenoh_rtt_median_us: median,
            zenoh_rtt_p99_us: us(rtts[rtts.len() * 99 / 100]),
            ratio_to_rtt_bound: distributed * mean * 1e-6,
            ratio_to_median_rtt_bound: distributed * median * 1e-6,
            digest_matches,
        }
    }
}

/// The run of the median ratio (the lower middle one of an even count).
fn typical(runs: &[RunFigures]) -> RunFigures {
    let mut sorted = runs.to_vec();
    sorted.sort_by(|a, b| a.ratio_to_rtt_bound.total_cmp(&b.ratio_to_rtt_bound));
    sorted[(sorted.len() - 1) / 2]
}

pub fn bench(args: &BenchArgs) -> ExitCode {
    match measure(args) {
        Ok(figures) => {
            println!(
                "scenario                 {} ({} steps)",
                figures.scenario, figures.steps
            );
            println!(
                "in-process               {:>10.0} steps/s",
                figures.in_process_steps_per_second
            );
            println!(
                "distributed              {:>10.0} steps/s",
                figures.distributed_steps_per_second
            );
            println!(
                "zenoh round trip         {:>10.1} us mean, {:.1} us median, {:.1} us p99 ({} bytes): bound {:.0} steps/s",
                figures.zenoh_rtt_us,
                figures.zenoh_rtt_median_us,
                figures.zenoh_rtt_p99_us,
                figures.message_bytes,
                1e6 / figures.zenoh_rtt_us
            );
            println!(
                "distributed / bound      {:>10.3} (to the median's bound: {:.3})",
                figures.ratio_to_rtt_bound, figures.ratio_to_median_rtt_bound
            );
            if figures.runs.len() > 1 {
                println!(
                    "distributed runs         {:>10} (figures of the one with the median ratio)",
                    figures.runs.len()
                );
            }
            println!("digests match            {:>10}", figures.digests_match);
            println!("secured (mTLS + ACL)     {:>10}", figures.secure);
            if let Some(path) = &args.json {
                let text = serde_json::to_string_pretty(&figures).expect("figures serialise");
                if let Err(e) = std::fs::write(path, text + "\n") {
                    eprintln!("error: cannot write {}: {e}", path.display());
                    return ExitCode::from(1);
                }
            }
            if figures.digests_match {
                ExitCode::SUCCESS
            } else {
                eprintln!("error: the distributed digest differs from the in-process digest");
                ExitCode::from(1)
            }
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}

fn measure(args: &BenchArgs) -> anyhow::Result<Figures> {
    let scenario = skidsim_scenario::load(&args.scenario)?;
    let cpu = args.placement.cpu();
    let lowlatency = args.placement.lowlatency(args.secure)?;

    let mut run = InProcessRun::new(&scenario);
    let mut in_process_digest = RunDigest::new();
    let t = Instant::now();
    run.run_to_end(|s| in_process_digest.add(s))?;
    let in_process = scenario.steps as f64 / t.elapsed().as_secs_f64();

    let credentials = args.secure.then(RunCredentials::temporary).transpose()?;
    let root = credentials.as_ref().map(|c| c.root().to_path_buf());
    let message_bytes = sample_message_size(&scenario);
    let in_process_digest = in_process_digest.hex();
    let mut runs = Vec::new();
    for i in 1..=args.repeat {
        let (distributed, mut rtts, digest) =
            measure_distributed(args, &scenario, message_bytes, lowlatency, root.as_deref())?;
        let run = RunFigures::new(distributed, &mut rtts, digest == in_process_digest);
        if args.repeat > 1 {
            eprintln!(
                "run {i}/{}: {:.0} steps/s, round trip {:.1} us mean, ratio to the bound {:.3}",
                args.repeat,
                run.distributed_steps_per_second,
                run.zenoh_rtt_us,
                run.ratio_to_rtt_bound
            );
        }
        runs.push(run);
    }
    let typical_run = typical(&runs);
    Ok(Figures {
        scenario: scenario.name.clone(),
        steps: scenario.steps,
        in_process_steps_per_second: in_process,
        distributed_steps_per_second: typical_run.distributed_steps_per_second,
        zenoh_rtt_us: typical_run.zenoh_rtt_us,
        zenoh_rtt_median_us: typical_run.zenoh_rtt_median_us,
        zenoh_rtt_p99_us: typical_run.zenoh_rtt_p99_us,
        message_bytes,
        ratio_to_rtt_bound: typical_run.ratio_to_rtt_bound,
        ratio_to_median_rtt_bound: typical_run.ratio_to_median_rtt_bound,
        digests_match: runs.iter().all(|r| r.digest_matches),
        cpu,
        lowlatency,
        secure: args.secure,
        runs,
    })
}

/// One distributed run between two halves of its round trips: this machine's speed moves
/// between phases within seconds, and the bound should see the same phases as the run. Returns
/// the run's steps/s, the round trips and the run's digest.
fn measure_distributed(
    args: &BenchArgs,
    scenario: &Scenario,
    message_bytes: usize,
    lowlatency: bool,
    credentials: Option<&Path>,
) -> anyhow::Result<(f64, Vec<Duration>, String)> {
    let half = args.round_trips.max(200) / 2;
    let mut rtts = round_trips(args, half, message_bytes, lowlatency, credentials)?;
    let logs = tempfile_dir()?;
    let launch = Launch {
        bin_dir: default_bin_dir(),
        log_dir: logs.clone(),
        events: None,
        event_log: None,
        lowlatency,
        cpu: args.placement.cpu(),
        aux_cpu: args.placement.aux_cpu(),
        run_id: None,
        port: None,
        credentials: credentials.map(Path::to_path_buf),
        checkpoint_file: None,
        resume: false,
        keep_checkpoints: None,
        real_time: None,
        restarts: 0,
        faults: vec![],
        master: MasterSettings::default(),
        record: true,
        components: Default::default(),
        status_in: None,
    };
    let mut digest = RunDigest::new();
    let outcome = run_network(
        &args.scenario,
        scenario,
        0,
        &launch,
        &AtomicBool::new(false),
        |event| {
            if let Recorded::Sample(s) = event {
                digest.add(s);
            }
            Ok(())
        },
    )?;
    if let Some(e) = outcome.error {
        bail!(
            "the distributed run failed: {e} (logs in {})",
            logs.display()
        );
    }
    let _ = std::fs::remove_dir_all(&logs);
    rtts.extend(round_trips(
        args,
        half,
        message_bytes,
        lowlatency,
        credentials,
    )?);
    Ok((
        digest.samples() as f64 / outcome.loop_seconds,
        rtts,
        digest.hex(),
    ))
}

pub(crate) fn tempfile_dir() -> anyhow::Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("skidsim-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

/// The encoded size of the plant's state message, the sample of the loop's round trip.
fn sample_message_size(scenario: &Scenario) -> usize {
    let header = Header {
        protocol: PROTOCOL_VERSION,
        run: "bench-run-id-of-typical-length".into(),
        source: "plant".into(),
        step: 50_000,
        epoch: 0,
    };
    let sample = StateSample {
        truth: scenario.initial,
        measured: scenario.initial,
        env: skidsim_model::plant::Environment {
            friction: scenario.initial_friction,
            disturbance: [0.0; 3],
        },
    };
    encode(&header, &Data::Sample(sample)).len()
}

/// Round trips between a ping and a pong child process, placed as the loop's plant and
/// controller are (a process of their own each: a Zenoh runtime keeps the placement of the
/// thread that started it, so this process, which recorded the distributed run, would not do).
/// The raw round trip between two processes, secured with the plant's and the controller's
/// credentials in `credentials` (the ping and the pong put those two's data keys).
fn round_trips(
    args: &BenchArgs,
    count: usize,
    size: usize,
    lowlatency: bool,
    credentials: Option<&Path>,
) -> anyhow::Result<Vec<Duration>> {
    let run = format!("bench-{}", std::process::id());
    let port = free_loopback_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let exe = std::env::current_exe()?;
    let child = |args_: &[&str], identity: &str| -> Command {
        let mut cmd = Command::new(&exe);
        cmd.args(args_)
            .args(["--run-id", &run])
            .stdin(Stdio::null());
        if let Some(dir) = credentials {
            cmd.arg("--credentials").arg(dir.join(identity));
        }
        if lowlatency {
            cmd.arg("--lowlatency");
        }
        if let Some(cpu) = args.placement.cpu() {
            pin_loop_command(&mut cmd, cpu);
        }
        small_zenoh_runtime(&mut cmd, lowlatency);
        cmd
    };
    let count = count.to_string();
    let mut ping = child(
        &[
            "ping",
            "--listen",
            &endpoint,
            "--size",
            &size.to_string(),
            "--count",
            &count,
        ],
        "plant",
    );
    let ping = ping
        .stdout(Stdio::piped())
        .spawn()
        .context("starting the ping process")?;
    let mut pong = child(&["pong", "--connect", &endpoint], "controller")
        .spawn()
        .context("starting the pong process")?;
    let output = ping.wait_with_output();
    let _ = pong.kill();
    let _ = pong.wait();
    let output = output?;
    if !output.status.success() {
        bail!("the ping process failed: {}", output.status);
    }
    let nanos: Vec<u64> =
        serde_json::from_slice(&output.stdout).context("the ping process's output")?;
    Ok(nanos.into_iter().map(Duration::from_nanos).collect())
}

/// `skidsim ping`: measures round trips and prints them (ns) as JSON.
pub fn ping_command(args: &PingArgs) -> ExitCode {
    let network = NetworkOptions {
        listen: args.listen.clone(),
        connect: args.connect.clone(),
        lowlatency: args.lowlatency,
        config_file: None,
        credentials: args.credentials.clone(),
        mode: args.zenoh_mode,
    };
    let result = Keys::new(&args.run_id)
        .map_err(|e| e.to_string())
        .and_then(|keys| ping(&network, &keys, args.size, args.count / 10, args.count));
    match result {
        Ok(rtts) => {
            let nanos: Vec<u64> = rtts.iter().map(|d| d.as_nanos() as u64).collect();
            println!(
                "{}",
                serde_json::to_string(&nanos).expect("numbers serialise")
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}

/// `skidsim pong`: echoes the bench's pings.
pub fn pong(args: &PongArgs) -> ExitCode {
    let network = NetworkOptions {
        listen: args.listen.clone(),
        connect: args.connect.clone(),
        lowlatency: args.lowlatency,
        config_file: None,
        credentials: args.credentials.clone(),
        mode: args.zenoh_mode,
    };
    let result = Keys::new(&args.run_id)
        .map_err(|e| e.to_string())
        .and_then(|keys| echo(&network, &keys));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}
