//! A run of the lockstep runtime with no robot in it: a `gust` federate publishes a gust of
//! wind (a force) at every step, from a pseudo-random generator it snapshots at the
//! checkpoints, and a `tally` recorder adds the gusts up. The time-master ([`serve`]) and both
//! participants ([`drive`]) run on threads of this process, over Zenoh on loopback.
//!
//! What a participant written against the runtime provides is its [`Stepper`]: how to compute
//! a step from its inputs, how to publish what waits, and how to snapshot and restore itself.
//!
//! Run it with `cargo run --release -p skidsim-lockstep --example gust_tally`; the
//! test `lockstep/tests/examples.rs` runs it too.

use std::net::TcpStream;
use std::time::{Duration, Instant};

use skidsim_lockstep::drive::{drive, Stepper};
use skidsim_lockstep::master::MasterConfig;
use skidsim_lockstep::network::{free_loopback_port, NetworkOptions};
use skidsim_lockstep::participant::{Participant, ParticipantSpec, Stop};
use skidsim_lockstep::poller::Driving;
use skidsim_lockstep::time_master::{serve, MasterRun, RunFiles};
use skidsim_protocol::events::ScheduledEvent;
use skidsim_protocol::keys::Keys;
use skidsim_protocol::snapshot::{decode_snapshot, encode_snapshot};
use skidsim_protocol::wire::{AnySample, Role, RunConfig, Topic};

/// Steps of the run, and a checkpoint every so many of them.
pub const STEPS: u64 = 2_000;
const CHECKPOINT_EVERY: u64 = 500;
const TIMEOUT: Duration = Duration::from_secs(30);

/// The gust of step k from the generator's state: a splitmix64 step, mapped to ±5 N.
fn next_gust(state: &mut u64) -> f64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64 * 10.0 - 5.0
}

/// The sum of the run's gusts computed in one loop, without the runtime: what the tally must
/// find.
pub fn expected_total(seed: u64) -> f64 {
    let mut state = seed;
    (0..STEPS).map(|_| next_gust(&mut state)).sum()
}

/// The federate: one gust per step on the force topic.
struct Gust {
    state: u64,
}

impl Stepper for Gust {
    async fn step(
        &mut self,
        p: &mut Participant,
        k: u64,
        _: &[ScheduledEvent],
    ) -> Result<(), Stop> {
        p.publish(Topic::Force, k, &[next_gust(&mut self.state), 0.0, 0.0])
    }

    fn flush(&mut self, _: &mut Participant) -> Result<(), Stop> {
        Ok(())
    }

    fn snapshot(&mut self) -> Vec<u8> {
        encode_snapshot(&self.state)
    }

    fn restore(&mut self, snapshot: &[u8]) -> Result<(), String> {
        self.state = decode_snapshot(snapshot)?;
        Ok(())
    }
}

/// The recorder: adds up the gusts in step order; its digest is the total.
struct Tally {
    total: f64,
}

impl Stepper for Tally {
    async fn step(
        &mut self,
        p: &mut Participant,
        k: u64,
        _: &[ScheduledEvent],
    ) -> Result<(), Stop> {
        match p.receive(Topic::Force, k).await? {
            AnySample::Force([x, _, _]) => {
                self.total += x;
                Ok(())
            }
            _ => Err(Stop::Aborted(format!(
                "step {k}: the force topic carried no force"
            ))),
        }
    }

    fn flush(&mut self, _: &mut Participant) -> Result<(), Stop> {
        Ok(())
    }

    fn snapshot(&mut self) -> Vec<u8> {
        encode_snapshot(&self.total)
    }

    fn restore(&mut self, snapshot: &[u8]) -> Result<(), String> {
        self.total = decode_snapshot(snapshot)?;
        Ok(())
    }

    fn digest(&self) -> Option<String> {
        Some(format!("{:016x}", self.total.to_bits()))
    }
}

fn spec(name: &str, role: Role, inputs: &[(Topic, &str)], outputs: &[Topic]) -> ParticipantSpec {
    ParticipantSpec {
        name: name.into(),
        role,
        blocking: false,
        inputs: inputs.iter().map(|(t, s)| (*t, s.to_string())).collect(),
        outputs: outputs.to_vec(),
        join_timeout: TIMEOUT,
        stall_timeout: TIMEOUT,
    }
}

/// Waits until something listens on the port (the time-master's endpoint), or fails.
fn wait_listening(port: u16) -> Result<(), String> {
    let deadline = Instant::now() + TIMEOUT;
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        if Instant::now() > deadline {
            return Err(format!("nothing listens on port {port} after {TIMEOUT:?}"));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}

/// Runs the gust and the tally to the end; returns the tally's total.
pub fn run(seed: u64) -> Result<f64, String> {
    let port = free_loopback_port().map_err(|e| e.to_string())?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let run_id = format!("gust-tally-{}-{port}", std::process::id());
    let master = MasterRun {
        network: NetworkOptions {
            listen: vec![endpoint.clone()],
            ..NetworkOptions::default()
        },
        keys: Keys::new(&run_id).map_err(|e| e.to_string())?,
        config: MasterConfig {
            run: RunConfig {
                // No scenario: the participants of this run need none.
                scenario_toml: String::new(),
                events: vec![],
                steps: STEPS,
                window: 256,
                force_from: None,
                checkpoint_every: CHECKPOINT_EVERY,
            },
            expected: vec![
                ("gust".into(), Role::Federate),
                ("tally".into(), Role::Recorder),
            ],
            heartbeat_timeout_ms: 5_000,
            stall_timeout_ms: 0,
            recovery_timeout_ms: 0,
            steps_per_ms: None,
        },
        dt: 0.01,
        saved: None,
        join_timeout: TIMEOUT,
        files: RunFiles::default(),
    };
    let master = std::thread::spawn(move || serve(master));
    wait_listening(port)?;

    let network = NetworkOptions {
        listen: vec!["tcp/127.0.0.1:0".into()],
        connect: vec![endpoint],
        ..NetworkOptions::default()
    };
    let (gust_network, gust_run) = (network.clone(), run_id.clone());
    let gust = std::thread::spawn(move || {
        let p = Participant::join(
            &gust_network,
            &gust_run,
            spec("gust", Role::Federate, &[], &[Topic::Force]),
        )?;
        drive(p, Gust { state: seed }, STEPS, Driving::OnThread)
    });
    let tally = Participant::join(
        &network,
        &run_id,
        spec("tally", Role::Recorder, &[(Topic::Force, "gust")], &[]),
    )
    .map_err(|e| format!("tally: {e}"))?;
    let reports = drive(tally, Tally { total: 0.0 }, STEPS, Driving::OnThread)
        .map_err(|e| format!("tally: {e}"))?;

    gust.join()
        .map_err(|_| "the gust panicked".to_string())?
        .map_err(|e| format!("gust: {e}"))?;
    let completed = master
        .join()
        .map_err(|_| "the time-master panicked".to_string())??;
    if !completed {
        return Err("the time-master says the run did not complete".into());
    }
    let digest = reports
        .iter()
        .find(|r| r.name == "tally")
        .and_then(|r| r.progress.digest.clone())
        .ok_or("the tally reported no total")?;
    let bits = u64::from_str_radix(&digest, 16).map_err(|e| e.to_string())?;
    Ok(f64::from_bits(bits))
}

fn main() -> std::process::ExitCode {
    let seed = 7;
    match run(seed) {
        Ok(total) => {
            println!(
                "{STEPS} gusts, total {total:.6} N (computed in one loop: {:.6} N)",
                expected_total(seed)
            );
            std::process::ExitCode::SUCCESS
        }
        Err(why) => {
            eprintln!("gust_tally: {why}");
            std::process::ExitCode::FAILURE
        }
    }
}
