//! The command line.

use std::path::PathBuf;

use crate::formats::{Format, DEFAULT_FORMATS};
use crate::launch::MasterSettings;
use crate::process_faults::{ProcessFault, ProcessFaultKind};
use clap::{Args, Parser, Subcommand};

#[derive(Parser)]
#[command(name = "skidsim", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run a scenario: record samples.csv, plots and summary.json. By default the plant,
    /// controller, trajectory and time-master run as services over Zenoh on this machine.
    Run(RunArgs),
    /// Join a run started elsewhere (e.g. under docker compose) as its recorder.
    Record(RecordArgs),
    /// Continue a distributed run that stopped (its time-master died, or a service could not be
    /// replaced) from its last checkpoint, in the same output directory; or, with --at, fork a
    /// new run from a kept checkpoint of a run.
    Resume(ResumeArgs),
    /// Compare two runs (output folders or samples.csv files): the first step and columns that
    /// differ, the checkpoint before it, and the largest difference per column.
    Diff(DiffArgs),
    /// Measure the in-process run, the distributed run and a raw Zenoh round trip.
    Bench(BenchArgs),
    /// Make the credentials of secured runs: a certificate authority and, in DIR/<identity>/,
    /// a certificate, key and access control for every participant, the time-master, the
    /// `injector` and `observer` clients and the routers.
    Credentials(CredentialsArgs),
    /// A Zenoh router linking the hosts of a run: the services of its site connect to it as
    /// clients (--zenoh-mode client), and it links to the other sites' routers (docs/hosts.md).
    Router(RouterArgs),
    /// The far end of the bench's Zenoh round trip (started by `skidsim bench`).
    #[command(hide = true)]
    Pong(PongArgs),
    /// The near end of the bench's Zenoh round trip: prints the round trips in ns, as JSON.
    #[command(hide = true)]
    Ping(PingArgs),
}

/// What a recorder writes.
#[derive(Args, Clone)]
pub struct OutputArgs {
    /// Output directory [default: out/<scenario name>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Write every N-th step to the sample files (the digest and summary still cover every
    /// step).
    #[arg(long, value_name = "N", default_value_t = 1,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub every: u64,
    #[command(flatten)]
    pub recording: RecordingArgs,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// The sample files a recorder writes, and its live view.
#[derive(Args, Clone)]
pub struct RecordingArgs {
    /// The sample files to write: csv (samples.csv), parquet (samples.parquet), mcap (run.mcap,
    /// for Foxglove); what each is for and costs: docs/formats.md.
    #[arg(long, value_name = "FORMAT,...", value_delimiter = ',', default_value = DEFAULT_FORMATS,
          env = "SKIDSIM_FORMATS")]
    pub formats: Vec<Format>,
    /// Serve the run live to Foxglove (its WebSocket protocol) on ADDR while it goes on: the
    /// channels of run.mcap (docs/formats.md). Pace the run with --real-time to watch it.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = DEFAULT_LIVE,
          env = "SKIDSIM_LIVE")]
    pub live: Option<std::net::SocketAddr>,
}

/// `--live` without an address: Foxglove's default port, on loopback.
const DEFAULT_LIVE: &str = "127.0.0.1:8765";

/// How the local network of services is laid out.
#[derive(Args, Clone)]
pub struct PlacementArgs {
    /// Pin the plant and the controller (the lockstep round trip) to this CPU, under batch
    /// scheduling (SCHED_BATCH: a thread one wakes does not preempt the other).
    #[arg(
        long,
        value_name = "CPU",
        default_value_t = 0,
        conflicts_with = "no_pin"
    )]
    pub cpu: usize,
    /// Pin the time-master, the trajectory and the recorder to this CPU [default: the next CPU,
    /// or the same one on a single-CPU machine].
    #[arg(long, value_name = "CPU", conflicts_with = "no_pin")]
    pub aux_cpu: Option<usize>,
    /// Leave the processes to the scheduler (no pinning, default scheduling policy).
    #[arg(long)]
    pub no_pin: bool,
    /// Zenoh's low-latency transport (clients of either transport connect). Not the default: it
    /// is not faster than the default, and with it Zenoh 1.10.2 stalled now and then at the
    /// start of a run or after a service was restarted (docs/speed.md). Not with a secured run.
    #[arg(long)]
    pub lowlatency: bool,
}

/// Whether a local run is secured (mutual TLS and access control).
#[derive(Args, Clone)]
pub struct SecureArgs {
    /// Secure the run with credentials made for it in a private temporary folder, removed at the
    /// end (clients cannot join: use --credentials for that).
    #[arg(long, conflicts_with = "credentials")]
    pub secure: bool,
    /// Secure the run with these credentials (`skidsim credentials DIR`), e.g. to let clients
    /// join with DIR/injector or DIR/observer.
    #[arg(long, value_name = "DIR", env = "SKIDSIM_RUN_CREDENTIALS")]
    pub credentials: Option<PathBuf>,
}

impl PlacementArgs {
    /// Whether the run's services use Zenoh's low-latency transport. Not for a secured run: with
    /// mutual TLS it now and then left the controller and the trajectory without an answer from
    /// the time-master at join, which the universal transport did not (docs/speed.md).
    pub fn lowlatency(&self, secured: bool) -> anyhow::Result<bool> {
        if self.lowlatency && secured {
            anyhow::bail!(
                "--lowlatency cannot be used with a secured run: with mutual TLS it left \
                 participants without an answer from the time-master at join"
            );
        }
        Ok(self.lowlatency)
    }

    pub fn cpu(&self) -> Option<usize> {
        (!self.no_pin).then_some(self.cpu)
    }

    pub fn aux_cpu(&self) -> Option<usize> {
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        (!self.no_pin).then(|| self.aux_cpu.unwrap_or((self.cpu + 1) % cpus))
    }
}

#[derive(Args)]
pub struct RunArgs {
    /// The scenario file (TOML).
    pub scenario: PathBuf,
    /// Compose the cores in this process instead of starting the network of services.
    #[arg(long, conflicts_with_all = ["secure", "credentials"])]
    pub in_process: bool,
    /// Replay this event log (JSON, as the time-master writes it to <out>/events.json) instead
    /// of the scenario's events.
    #[arg(long, value_name = "LOG")]
    pub events: Option<PathBuf>,
    /// The run id of the distributed run [default: <scenario name>-<pid>-<time>].
    #[arg(long, value_name = "ID", conflicts_with = "in_process")]
    pub run_id: Option<String>,
    /// The loopback TCP port of the time-master, where clients connect [default: a free port].
    #[arg(long, value_name = "PORT", conflicts_with = "in_process")]
    pub port: Option<u16>,
    /// Pace the run at this multiple of real time (1: one simulated second per second), to watch
    /// it live or to let clients that act on the wall clock keep up [default: as fast as it goes].
    #[arg(long, value_name = "FACTOR", value_parser = skidsim_services::service::parse_real_time, conflicts_with = "in_process")]
    pub real_time: Option<f64>,
    /// Keep every checkpoint (each `checkpoint_every` of the scenario) in <out>/checkpoints/,
    /// or with `=T,...` those at these times (s) only, so that runs which differ from this one
    /// only from some time on can start there (`skidsim resume <out> --at T`).
    #[arg(long, value_name = "T,...", num_args = 0..=1, require_equals = true, value_delimiter = ',')]
    pub keep_checkpoints: Option<Vec<f64>>,
    /// Only supervise: this process does not join as the recorder, so no samples.csv, plots nor
    /// summary.json (the event log and the services' logs are written), for clients that read
    /// the run themselves.
    #[arg(long, conflicts_with_all = ["in_process", "kill", "hang", "keep_checkpoints"])]
    pub no_record: bool,
    #[command(flatten)]
    pub master: MasterArgs,
    #[command(flatten)]
    // Boxed: three optional components would make `Run` the one large variant of `Command`.
    pub components: Box<ComponentArgs>,
    #[command(flatten)]
    pub recovery: RecoveryArgs,
    #[command(flatten)]
    pub output: OutputArgs,
    #[command(flatten)]
    pub placement: PlacementArgs,
    #[command(flatten)]
    pub security: SecureArgs,
}

/// Python components or FMI units in the place of services (docs/components.md).
#[derive(Args, Clone, Debug, Default)]
pub struct ComponentArgs {
    /// A Python class in the place of the controller service: FILE.py:CLASS, a subclass of
    /// skidsim.Controller, or FILE.fmu, an FMI 2.0 or 3.0 co-simulation unit [default: the
    /// scenario's `[components] controller`, else the service].
    #[arg(long, value_name = "FILE.py:CLASS|FILE.fmu", value_parser = skidsim_scenario::ComponentSpec::parse, conflicts_with = "in_process")]
    pub controller: Option<skidsim_scenario::ComponentSpec>,
    /// A Python class in the place of the plant service: FILE.py:CLASS, a subclass of
    /// skidsim.Plant, or FILE.fmu, an FMI 2.0 or 3.0 co-simulation unit [default: the
    /// scenario's `[components] plant`, else the service].
    #[arg(long, value_name = "FILE.py:CLASS|FILE.fmu", value_parser = skidsim_scenario::ComponentSpec::parse, conflicts_with = "in_process")]
    pub plant: Option<skidsim_scenario::ComponentSpec>,
    /// A Python class in the place of the trajectory service: FILE.py:CLASS, a subclass of
    /// skidsim.Trajectory [default: the scenario's `[components] trajectory`, else the service].
    #[arg(long, value_name = "FILE.py:CLASS", value_parser = skidsim_scenario::ComponentSpec::parse, conflicts_with = "in_process")]
    pub trajectory: Option<skidsim_scenario::ComponentSpec>,
    /// The Python that runs components, with the skidsim package [default: $SKIDSIM_PYTHON,
    /// else the checkout's .venv, else python3].
    #[arg(long, value_name = "PATH", env = "SKIDSIM_PYTHON")]
    pub python: Option<PathBuf>,
}

impl SecureArgs {
    pub fn secured(&self) -> bool {
        self.secure || self.credentials.is_some()
    }

    /// The run's credentials: none, the given ones, or temporary ones made now.
    pub fn credentials(&self) -> anyhow::Result<Option<crate::run_credentials::RunCredentials>> {
        use crate::run_credentials::RunCredentials;
        Ok(match (&self.credentials, self.secure) {
            (Some(dir), _) => Some(RunCredentials::Given(dir.clone())),
            (None, true) => Some(RunCredentials::temporary()?),
            (None, false) => None,
        })
    }
}

/// Who else takes part in a local run, and the time-master's settings for it; unset, the
/// time-master's defaults (`time-master --help`), which checks the values.
#[derive(Args, Clone, Debug, Default)]
pub struct MasterArgs {
    /// A federate the run waits for at its barrier, besides the services (repeatable): a client
    /// that joins under this name (the Python client's `Federate`), blocking or not.
    #[arg(long = "federate", value_name = "NAME", conflicts_with_all = ["in_process", "secure"])]
    pub federates: Vec<String>,
    /// The federate (one of --federate) whose force samples the plant applies at every step.
    #[arg(long, value_name = "NAME", requires = "federates")]
    pub force_federate: Option<String>,
    /// How many steps grants may run ahead of the slowest participant.
    #[arg(long, value_name = "STEPS", conflicts_with = "in_process")]
    pub window: Option<u64>,
    /// A participant not heard from for this long (ms) is lost.
    #[arg(long, value_name = "MS", conflicts_with = "in_process")]
    pub heartbeat_timeout_ms: Option<u64>,
    /// How long (ms) the time-master waits for the replacement of a lost participant [default:
    /// 0 with --restarts 0, else the time-master's].
    #[arg(long, value_name = "MS", conflicts_with = "in_process")]
    pub recovery_timeout_ms: Option<u64>,
    /// Seconds every participant has to join and to pass the readiness barrier.
    #[arg(long, value_name = "SECONDS", conflicts_with = "in_process")]
    pub join_timeout: Option<f64>,
}

impl From<&MasterArgs> for MasterSettings {
    fn from(args: &MasterArgs) -> MasterSettings {
        MasterSettings {
            federates: args.federates.clone(),
            force_federate: args.force_federate.clone(),
            window: args.window,
            heartbeat_timeout_ms: args.heartbeat_timeout_ms,
            recovery_timeout_ms: args.recovery_timeout_ms,
            join_timeout: args.join_timeout,
        }
    }
}

/// Recovery from lost services, and faults inflicted on purpose to exercise it.
#[derive(Args, Clone)]
pub struct RecoveryArgs {
    /// How often each service may be restarted after it died or hung; the run then goes back
    /// to its last checkpoint (the scenario's `checkpoint_every`). 0: a lost service fails the
    /// run at once.
    #[arg(
        long,
        value_name = "N",
        default_value_t = 3,
        conflicts_with = "in_process"
    )]
    pub restarts: u32,
    /// Send SIGKILL to a service once the run reaches a time, e.g. plant-service@30 (repeatable).
    /// The time is that of the samples recorded; the services may be up to the grant window
    /// (4 096 steps) ahead of them, so a fault that late may find a service done.
    #[arg(long, value_name = "SERVICE@SECONDS", value_parser = parse_kill, conflicts_with = "in_process")]
    pub kill: Vec<ProcessFault>,
    /// Send SIGSTOP to a service (it hangs) once the run reaches a time (repeatable), as
    /// --kill.
    #[arg(long, value_name = "SERVICE@SECONDS", value_parser = parse_hang, conflicts_with = "in_process")]
    pub hang: Vec<ProcessFault>,
}

impl RecoveryArgs {
    pub fn faults(&self) -> Vec<ProcessFault> {
        self.kill.iter().chain(&self.hang).cloned().collect()
    }
}

fn parse_kill(text: &str) -> Result<ProcessFault, String> {
    ProcessFault::parse(ProcessFaultKind::Kill, text)
}

fn parse_hang(text: &str) -> Result<ProcessFault, String> {
    ProcessFault::parse(ProcessFaultKind::Hang, text)
}

#[derive(Args)]
pub struct ResumeArgs {
    /// The output directory of the run (with its summary.json, samples.csv and
    /// checkpoint.bin); with --at, the run to fork.
    pub out: PathBuf,
    /// Fork instead: start a new run from this run's checkpoint at T seconds (kept by `skidsim
    /// run --keep-checkpoints`), with --scenario and --events from T on, into --out. Its digest
    /// is that of the new run computed from step 0.
    #[arg(long, value_name = "T", requires = "fork_out")]
    pub at: Option<f64>,
    /// The fork's scenario: the same run as DIR's before T, with other faults or events from T
    /// on [default: DIR's scenario].
    #[arg(long, value_name = "FILE", requires = "at")]
    pub scenario: Option<PathBuf>,
    /// The fork's event log (JSON, as a run writes it to events.json) [default: its
    /// scenario's events].
    #[arg(long, value_name = "LOG", requires = "at")]
    pub events: Option<PathBuf>,
    /// The fork's output directory.
    #[arg(long = "out", value_name = "DIR", requires = "at")]
    pub fork_out: Option<PathBuf>,
    /// The fork's run id, when its base is a distributed run [default: <scenario name>-<pid>-<time>].
    #[arg(long, value_name = "ID", requires = "at")]
    pub run_id: Option<String>,
    /// Keep the fork's checkpoints in <out>/checkpoints/ (every one, or with `=T,...` those at
    /// these times), as `skidsim run --keep-checkpoints`.
    #[arg(long, value_name = "T,...", num_args = 0..=1, require_equals = true, value_delimiter = ',', requires = "at")]
    pub keep_checkpoints: Option<Vec<f64>>,
    /// Pace the resumed run at this multiple of real time, as `skidsim run --real-time` does
    /// (the clock starts at the checkpoint) [default: as fast as it goes].
    #[arg(long, value_name = "FACTOR", value_parser = skidsim_services::service::parse_real_time)]
    pub real_time: Option<f64>,
    #[command(flatten)]
    pub recording: RecordingArgs,
    #[command(flatten)]
    pub recovery: RecoveryArgs,
    #[command(flatten)]
    pub placement: PlacementArgs,
    /// A run that was secured is resumed secured again: with new credentials (--secure) or
    /// given ones (--credentials).
    #[command(flatten)]
    pub security: SecureArgs,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Where the cores of a run execute.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunMode {
    InProcess,
    Distributed,
}

impl RunArgs {
    pub fn mode(&self) -> RunMode {
        if self.in_process {
            RunMode::InProcess
        } else {
            RunMode::Distributed
        }
    }
}

#[derive(Args)]
pub struct RecordArgs {
    #[command(flatten)]
    pub service: skidsim_services::service::ServiceArgs,
    #[command(flatten)]
    pub output: OutputArgs,
    /// The output directory as the user's machine sees it, for the line that says where the
    /// output is (a recorder in a container writes to a mounted folder) [default: --out].
    #[arg(long, value_name = "PATH", env = "SKIDSIM_HOST_OUT")]
    pub host_out: Option<PathBuf>,
}

#[derive(Args)]
pub struct DiffArgs {
    /// A run's output directory (`skidsim run --out DIR`) or its samples.csv.
    pub a: PathBuf,
    /// The other run, compared with A.
    pub b: PathBuf,
    /// Write the comparison as JSON to FILE (`-`: standard output, instead of the text).
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

#[derive(Args)]
pub struct BenchArgs {
    /// The scenario to run in-process and distributed.
    #[arg(long, default_value = "scenarios/paper.toml")]
    pub scenario: PathBuf,
    /// Round trips measured by the raw Zenoh ping-pong, half before the distributed run and
    /// half after it (at least 200).
    #[arg(long, default_value_t = 100_000)]
    pub round_trips: usize,
    /// Distributed runs to make, each between two halves of its round trips; the figures
    /// printed are those of the run with the median ratio, and `--json` lists every run. Five by
    /// default: one run can land in another speed phase of the machine than its round trips
    /// (docs/speed.md).
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=50))]
    pub repeat: u32,
    /// Write the figures as JSON here.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    #[command(flatten)]
    pub placement: PlacementArgs,
    /// Measure secured runs: mutual TLS and access control, with credentials made for the bench.
    #[arg(long)]
    pub secure: bool,
    /// Compare this build with another: single benches (one distributed run each) alternated
    /// between this skidsim and the one given (another build's binary, its services beside
    /// it), `--pairs` times, with the medians of both and the ratio of each pair.
    #[arg(long, value_name = "SKIDSIM", conflicts_with_all = ["json", "repeat"])]
    pub against: Option<PathBuf>,
    /// Pairs of single benches with `--against`.
    #[arg(long, default_value_t = 4, requires = "against",
          value_parser = clap::value_parser!(u32).range(1..=50))]
    pub pairs: u32,
}

#[derive(Args)]
pub struct CredentialsArgs {
    /// The folder to create (owner-only; it must not exist). Keep it out of the repository.
    pub dir: PathBuf,
    /// The participants of the runs these credentials are for, as NAME=ROLE (as the
    /// time-master's --participants).
    #[arg(
        long,
        env = "SKIDSIM_PARTICIPANTS",
        value_delimiter = ',',
        default_value = skidsim_lockstep::access::DEFAULT_PARTICIPANTS
    )]
    pub participants: Vec<String>,
    /// Days the certificates are valid.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..=3650))]
    pub days: u32,
    /// Router identities to make as well (`skidsim router --credentials DIR/<NAME>`), which the
    /// access control lets forward the run's messages between hosts.
    #[arg(long, value_name = "NAME,...", value_delimiter = ',')]
    pub routers: Vec<String>,
}

#[derive(Args)]
pub struct RouterArgs {
    /// Zenoh endpoint(s) to listen on, where this site's services and the other routers connect,
    /// e.g. tcp/10.0.0.1:7447.
    #[arg(long, value_delimiter = ',', required = true)]
    pub listen: Vec<String>,
    /// Other routers to link to (each pair of routers needs one side to connect).
    #[arg(long, value_delimiter = ',')]
    pub connect: Vec<String>,
    /// Run secured: this router's credentials folder (`skidsim credentials DIR --routers NAME`).
    /// Every endpoint is then TLS with client certificates (tcp/ is read as tls/) and the run's
    /// access control applies to what this router receives.
    #[arg(long, value_name = "DIR", env = "SKIDSIM_CREDENTIALS")]
    pub credentials: Option<PathBuf>,
}

#[derive(Args)]
pub struct PingArgs {
    #[arg(long)]
    pub run_id: String,
    #[arg(long)]
    pub credentials: Option<PathBuf>,
    #[arg(long, value_delimiter = ',')]
    pub listen: Vec<String>,
    /// Across hosts: the router to connect to (with --zenoh-mode client).
    #[arg(long, value_delimiter = ',')]
    pub connect: Vec<String>,
    #[arg(long, value_enum, default_value_t = skidsim_lockstep::network::Mode::Peer)]
    pub zenoh_mode: skidsim_lockstep::network::Mode,
    #[arg(long)]
    pub lowlatency: bool,
    #[arg(long)]
    pub size: usize,
    #[arg(long)]
    pub count: usize,
}

#[derive(Args)]
pub struct PongArgs {
    #[arg(long)]
    pub run_id: String,
    #[arg(long)]
    pub credentials: Option<PathBuf>,
    #[arg(long, value_delimiter = ',')]
    pub connect: Vec<String>,
    #[arg(long, value_delimiter = ',')]
    pub listen: Vec<String>,
    #[arg(long, value_enum, default_value_t = skidsim_lockstep::network::Mode::Peer)]
    pub zenoh_mode: skidsim_lockstep::network::Mode,
    #[arg(long)]
    pub lowlatency: bool,
}
