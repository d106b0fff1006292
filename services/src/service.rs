//! What the four service binaries share: their network flags (also read from the environment,
//! for compose), logging, the scenario the time-master sends, and the mapping of how a run
//! stopped to an exit code.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Args;

use skidsim_model::scenario::Scenario;

use skidsim_lockstep::access::outputs;
use skidsim_lockstep::drive::{drive, Stepper};
use skidsim_lockstep::network::{Mode, NetworkOptions};
use skidsim_lockstep::participant::{Participant, ParticipantSpec, Stop};
use skidsim_lockstep::poller::Driving;
use skidsim_lockstep::termination;
use skidsim_protocol::wire::{Role, Topic};

/// Exit codes of the services, documented in their `--help`.
pub const EXIT_CODES: &str = "Exit codes: 0 the run completed; 1 the run failed or was aborted (a participant died, hung or \
diverged); 2 bad arguments or configuration; 3 refused at join (protocol version, unknown participant).";

/// Flags every service takes.
#[derive(Args, Clone, Debug)]
pub struct ServiceArgs {
    /// The run to take part in: runs with different ids never see each other.
    #[arg(long, env = "SKIDSIM_RUN_ID")]
    pub run_id: String,
    /// Zenoh endpoint(s) to listen on, e.g. tcp/127.0.0.1:0 (port 0: any free port).
    #[arg(
        long,
        env = "SKIDSIM_LISTEN",
        value_delimiter = ',',
        default_value = "tcp/127.0.0.1:0"
    )]
    pub listen: Vec<String>,
    /// Zenoh endpoint(s) to connect to, usually the time-master's; gossip finds the others.
    #[arg(long, env = "SKIDSIM_CONNECT", value_delimiter = ',')]
    pub connect: Vec<String>,
    /// Use Zenoh's low-latency transport (with Zenoh 1.10.2, peers on the universal one still
    /// connect).
    #[arg(long, env = "SKIDSIM_LOWLATENCY")]
    pub lowlatency: bool,
    /// A Zenoh JSON5 configuration file to start from.
    #[arg(long, env = "SKIDSIM_ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
    /// Run secured: this process's credentials folder (made by `skidsim credentials`, one folder
    /// per identity). Every endpoint is then TLS with client certificates (tcp/ is read as tls/)
    /// and the run's access control applies.
    #[arg(long, env = "SKIDSIM_CREDENTIALS", value_name = "DIR")]
    pub credentials: Option<PathBuf>,
    /// Seconds to wait for the time-master to answer and for the readiness barrier.
    #[arg(long, env = "SKIDSIM_JOIN_TIMEOUT", default_value_t = 30.0)]
    pub join_timeout: f64,
    /// Zenoh's mode: `peer` (gossip connects this process directly to the other peers) or
    /// `client` (listen nowhere, everything through the router given with --connect: a host
    /// behind a router, docs/hosts.md).
    #[arg(long, env = "SKIDSIM_ZENOH_MODE", value_enum, default_value_t = Mode::Peer)]
    pub zenoh_mode: Mode,
}

impl ServiceArgs {
    pub fn network(&self) -> NetworkOptions {
        NetworkOptions {
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            lowlatency: self.lowlatency,
            config_file: self.zenoh_config.clone(),
            credentials: self.credentials.clone(),
            mode: self.zenoh_mode,
        }
    }

    pub fn join_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.join_timeout.clamp(0.1, 3600.0))
    }
}

/// Parses a multiple of real time (`--real-time`): a positive, finite number.
pub fn parse_real_time(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(f) if f.is_finite() && f > 0.0 => Ok(f),
        _ => Err(format!(
            "`{text}` is not a multiple of real time: give a positive number (1 = real time, 10 = ten times faster)"
        )),
    }
}

/// Logs to stderr, filtered by `RUST_LOG` (default: info, Zenoh's warnings, but not the TLS
/// link's warning on each link of a secured run that names are not checked: that is by design,
/// see [`skidsim_lockstep::access`]; its refused handshakes still show).
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| "info,zenoh=warn,zenoh_link_tls::utils=error".into());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

/// Logs how a service's run ended and turns it into its exit code.
pub fn exit_with(service: &str, result: Result<(), Stop>) -> ExitCode {
    match result {
        Ok(()) | Err(Stop::Finished) => {
            tracing::info!("{service}: run complete");
            ExitCode::SUCCESS
        }
        Err(stop) => {
            tracing::error!("{service}: {stop}");
            ExitCode::from(stop.exit_code() as u8)
        }
    }
}

/// Joins the run as `spec`, reads the scenario the time-master sent, lets `prepare` add inputs
/// the run's configuration reveals, builds the service's [`Stepper`] with `make` and
/// [drives](drive) it to the end of the run: the whole life of a participant service.
pub fn run_participant<S: Stepper + Send + 'static>(
    args: &ServiceArgs,
    spec: ParticipantSpec,
    driving: Driving,
    prepare: impl FnOnce(&mut Participant) -> Result<(), Stop>,
    make: impl FnOnce(&Participant, &Scenario) -> S,
) -> Result<(), Stop> {
    let network = args.network();
    network.check_identity(&spec.name).map_err(Stop::Refused)?;
    let mut participant = Participant::join(&network, &args.run_id, spec)?;
    let scenario = scenario_of(&participant)?;
    prepare(&mut participant)?;
    let stepper = make(&participant, &scenario);
    tracing::info!("{}: joined, {} steps", participant.name(), scenario.steps);
    let driving = driving.on_transport(args.lowlatency);
    drive(participant, stepper, scenario.steps, driving).map(drop)
}

/// The scenario of the run `p` joined, from the text the time-master sent.
pub fn scenario_of(p: &Participant) -> Result<Scenario, Stop> {
    skidsim_scenario::parse(&p.config().scenario_toml).map_err(|e| {
        Stop::Refused(format!(
            "the time-master's scenario does not parse here: {e}"
        ))
    })
}

/// The specification of a service participant with the usual timeouts.
pub fn spec(
    args: &ServiceArgs,
    name: &str,
    role: Role,
    inputs: &[(Topic, &str)],
) -> ParticipantSpec {
    ParticipantSpec {
        name: name.to_string(),
        role,
        blocking: false,
        inputs: inputs.iter().map(|(t, s)| (*t, s.to_string())).collect(),
        outputs: outputs(role).to_vec(),
        join_timeout: args.join_timeout(),
        stall_timeout: Duration::from_secs(30),
    }
}

/// The command line of a participant service.
#[derive(clap::Parser)]
#[command(version, after_help = EXIT_CODES)]
pub struct ParticipantCli {
    #[command(flatten)]
    pub service: ServiceArgs,
    /// Participant name, as the time-master expects it [default: the role's name].
    #[arg(long)]
    pub name: Option<String>,
}

/// What a participant service is: its binary, its `--help` headline, its role and inputs (its
/// outputs are its role's, [`outputs`], the keys the access control lets it put).
pub struct ServiceKind {
    pub binary: &'static str,
    pub about: &'static str,
    pub role: Role,
    pub inputs: &'static [(Topic, &'static str)],
    /// Which thread steps it ([`Driving`]).
    pub driving: Driving,
}

/// The whole `main` of a participant service: its command line, logging, the run
/// ([`run_participant`]) and the exit code.
pub fn serve_participant<S: Stepper + Send + 'static>(
    kind: &ServiceKind,
    prepare: impl FnOnce(&mut Participant) -> Result<(), Stop>,
    make: impl FnOnce(&Participant, &Scenario) -> S,
) -> ExitCode {
    use clap::{CommandFactory, FromArgMatches};
    let matches = ParticipantCli::command()
        .name(kind.binary)
        .about(kind.about)
        .get_matches();
    let cli = ParticipantCli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    init_logging();
    let name = cli
        .name
        .clone()
        .unwrap_or_else(|| kind.role.name().to_string());
    termination::install(termination::OnSignal::Exit(name.clone()));
    let spec = spec(&cli.service, &name, kind.role, kind.inputs);
    exit_with(
        &name,
        run_participant(&cli.service, spec, kind.driving, prepare, make),
    )
}
