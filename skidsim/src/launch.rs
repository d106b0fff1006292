//! How to launch a local run: the plain settings the commands give the supervisor (whatever
//! their command line), for the children it starts and the recorder it joins as.

use std::path::PathBuf;
use std::time::Duration;

use skidsim_protocol::saved::KeptCheckpoints;

use crate::components::Components;
use crate::process_faults::ProcessFault;

/// How to launch a run.
#[derive(Clone, Debug)]
pub struct Launch {
    /// Where the service binaries are.
    pub bin_dir: PathBuf,
    /// Each child's stdout and stderr go to `<log_dir>/<service>.log`.
    pub log_dir: PathBuf,
    /// Replay this event log instead of the scenario's events.
    pub events: Option<PathBuf>,
    /// Where the time-master writes the run's event log.
    pub event_log: Option<PathBuf>,
    pub lowlatency: bool,
    /// Pin the plant and the controller, whose round trip is every step's critical path, to this
    /// CPU (a round trip within one CPU is the cheapest: docs/speed.md).
    pub cpu: Option<usize>,
    /// Pin the others (time-master, trajectory, this recorder), which run beside the loop, to
    /// this CPU.
    pub aux_cpu: Option<usize>,
    /// The run id, or one made from the scenario's name, this process and the time.
    pub run_id: Option<String>,
    /// The time-master's loopback port, or a free one.
    pub port: Option<u16>,
    /// Secure the run with the credentials in this folder, one sub-folder per identity
    /// (`skidsim credentials`): each service gets its own.
    pub credentials: Option<PathBuf>,
    /// Where the time-master keeps the last checkpoint, for `skidsim resume`.
    pub checkpoint_file: Option<PathBuf>,
    /// Resume the run saved in `checkpoint_file` instead of starting it.
    pub resume: bool,
    /// Where the time-master keeps checkpoints (for forks), and which, if any.
    pub keep_checkpoints: Option<KeptCheckpoints>,
    /// Pace the run at this multiple of real time.
    pub real_time: Option<f64>,
    /// How often each service may be restarted after it was lost (0: a lost service fails the
    /// run).
    pub restarts: u32,
    /// Faults to inject into the run's processes.
    pub faults: Vec<ProcessFault>,
    /// The federates the run waits for, and the time-master's settings.
    pub master: MasterSettings,
    /// Whether this process joins as the recorder, or only supervises.
    pub record: bool,
    /// Python components in the place of services.
    pub components: Components,
    /// The output folder whose `status.json` follows the run ([`crate::run_status`]), if any.
    pub status_in: Option<PathBuf>,
}

/// The federates a run waits for and the time-master's settings (each unset: the
/// time-master's default).
#[derive(Clone, Debug, Default)]
pub struct MasterSettings {
    /// Federates the run waits for at its barrier, besides the services.
    pub federates: Vec<String>,
    /// The federate (one of `federates`) whose force samples the plant applies at every step.
    pub force_federate: Option<String>,
    /// How many steps grants may run ahead of the slowest participant.
    pub window: Option<u64>,
    /// A participant not heard from for this long (ms) is lost.
    pub heartbeat_timeout_ms: Option<u64>,
    /// How long (ms) the time-master waits for the replacement of a lost participant.
    pub recovery_timeout_ms: Option<u64>,
    /// Seconds every participant has to join and to pass the readiness barrier.
    pub join_timeout: Option<f64>,
}

/// How long the participants have to join: as given, else the services' default.
pub fn join_timeout(master: &MasterSettings) -> Duration {
    Duration::from_secs_f64(master.join_timeout.unwrap_or(30.0).clamp(0.1, 3600.0))
}

/// Where the time-master writes what it did.
pub fn master_report(launch: &Launch) -> PathBuf {
    launch.log_dir.join("time-master.json")
}
