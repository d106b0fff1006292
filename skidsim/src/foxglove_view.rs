//! The run as Foxglove sees it: the samples as well-known Foxglove messages (poses, transforms,
//! paths, log entries) and plot-able messages of the tracking errors, the inputs, the terrain and
//! the faults, every message stamped with its simulated time. The same channels go to run.mcap
//! (`--formats mcap`) and to the live view (`skidsim run --live`: Foxglove's WebSocket protocol);
//! docs/formats.md lists them, docs/foxglove-layout.json shows the paper's figures.

use std::fs::File;
use std::io::{self, BufWriter};
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;

use foxglove::messages::{
    log::Level, FrameTransform, FrameTransforms, Log, Pose, PoseInFrame, PosesInFrame, Quaternion,
    Timestamp, Vector3,
};
use foxglove::{Channel, Context, McapWriteOptions, McapWriterHandle, WebSocketServerHandle};
use skidsim_model::faults::flags;
use skidsim_model::sample::Sample;

use crate::columns::{column, columns};
use crate::rows::{Row, RowFile};

/// The frame the poses are given in, and those of the platform and of its reference.
const WORLD: &str = "world";
const PLATFORM: &str = "platform";
const PLATFORM_DESIRED: &str = "platform_desired";
/// Rows between two points of the paths, and points between two path messages: a 100 s run at
/// 1 ms has 1 000 points in its last path message, and 100 such messages.
const PATH_STRIDE: u64 = 100;
const PATH_MESSAGE_EVERY: u64 = 10;

const T: usize = column("t");
const POSE: [usize; 3] = columns(["x", "y", "theta"]);
const POSE_DESIRED: [usize; 3] = columns(["x_d", "y_d", "theta_d"]);
const TERRAIN: [usize; 2] = columns(["a1", "a2"]);
const DISTURBANCE: [usize; 3] = columns(["eps_eta1", "eps_eta2", "eps_eta3"]);
const FAULTS: usize = column("faults");
/// The fields of the plot-able messages, in their order.
const ARM: [usize; 6] = columns(["q1", "q2", "q1_d", "q2_d", "dq1", "dq2"]);
const ERRORS: [usize; 5] = columns(["e_x", "e_y", "e_theta", "e_q1", "e_q2"]);
const INPUTS: [usize; 9] = columns([
    "u1",
    "u2",
    "u_v",
    "tau1",
    "tau2",
    "u1_applied",
    "u2_applied",
    "tau1_applied",
    "tau2_applied",
]);
const TERRAIN_FIELDS: [usize; 7] = columns([
    "a1", "a2", "ahat1", "ahat2", "eps_eta1", "eps_eta2", "eps_eta3",
]);

/// The arm's joints: angles, their references and rates.
#[derive(foxglove::Encode)]
struct ArmJoints {
    q1: f64,
    q2: f64,
    q1_d: f64,
    q2_d: f64,
    dq1: f64,
    dq2: f64,
}

/// The tracking errors of the platform (m, rad) and of the arm's joints (rad).
#[derive(foxglove::Encode)]
struct TrackingErrors {
    e_x: f64,
    e_y: f64,
    e_theta: f64,
    e_q1: f64,
    e_q2: f64,
}

/// The control law's inputs and those the plant applied (after the actuator and link faults).
#[derive(foxglove::Encode)]
struct Inputs {
    u1: f64,
    u2: f64,
    u_v: f64,
    tau1: f64,
    tau2: f64,
    u1_applied: f64,
    u2_applied: f64,
    tau1_applied: f64,
    tau2_applied: f64,
}

/// The terrain's true friction, the controller's estimate of it and the disturbance.
#[derive(foxglove::Encode)]
struct Terrain {
    a1: f64,
    a2: f64,
    ahat1: f64,
    ahat2: f64,
    eps_eta1: f64,
    eps_eta2: f64,
    eps_eta3: f64,
}

/// The fault flags of the step ([`flags`]), whole and one field (0 or 1) per flag.
#[derive(foxglove::Encode)]
struct Faults {
    flags: u32,
    state_delay: u32,
    state_loss: u32,
    control_delay: u32,
    control_loss: u32,
    sensor_stuck: u32,
    sensor_bias: u32,
    sensor_noise: u32,
    saturation: u32,
    drive_loss_right: u32,
    drive_loss_left: u32,
    joint1_limit: u32,
    joint2_limit: u32,
    state_lost: u32,
    control_lost: u32,
}

impl Faults {
    fn of(bits: u32) -> Faults {
        let bit = |b: u32| u32::from(bits & b != 0);
        Faults {
            flags: bits,
            state_delay: bit(flags::STATE_DELAY),
            state_loss: bit(flags::STATE_LOSS),
            control_delay: bit(flags::CONTROL_DELAY),
            control_loss: bit(flags::CONTROL_LOSS),
            sensor_stuck: bit(flags::SENSOR_STUCK),
            sensor_bias: bit(flags::SENSOR_BIAS),
            sensor_noise: bit(flags::SENSOR_NOISE),
            saturation: bit(flags::SATURATION),
            drive_loss_right: bit(flags::DRIVE_LOSS_RIGHT),
            drive_loss_left: bit(flags::DRIVE_LOSS_LEFT),
            joint1_limit: bit(flags::JOINT1_LIMIT),
            joint2_limit: bit(flags::JOINT2_LIMIT),
            state_lost: bit(flags::STATE_LOST),
            control_lost: bit(flags::CONTROL_LOST),
        }
    }
}

/// The channels of a run, on a context of their own (so that two runs in one process never
/// share one).
pub struct RunChannels {
    context: Arc<Context>,
    tf: Channel<FrameTransforms>,
    pose: Channel<PoseInFrame>,
    pose_desired: Channel<PoseInFrame>,
    path: Channel<PosesInFrame>,
    path_desired: Channel<PosesInFrame>,
    arm: Channel<ArmJoints>,
    errors: Channel<TrackingErrors>,
    inputs: Channel<Inputs>,
    terrain: Channel<Terrain>,
    faults: Channel<Faults>,
    events: Channel<Log>,
}

/// The topics, as docs/formats.md lists them.
pub const TOPICS: [&str; 11] = [
    "/tf",
    "/platform/pose",
    "/platform/pose_desired",
    "/platform/path",
    "/platform/path_desired",
    "/arm/joints",
    "/errors",
    "/inputs",
    "/terrain",
    "/faults",
    "/events",
];

impl RunChannels {
    pub fn new() -> RunChannels {
        let context = Context::new();
        let [tf, pose, pose_desired, path, path_desired, arm, errors, inputs, terrain, faults, events] =
            TOPICS;
        let c = &context;
        RunChannels {
            tf: c.channel_builder(tf).build(),
            pose: c.channel_builder(pose).build(),
            pose_desired: c.channel_builder(pose_desired).build(),
            path: c.channel_builder(path).build(),
            path_desired: c.channel_builder(path_desired).build(),
            arm: c.channel_builder(arm).build(),
            errors: c.channel_builder(errors).build(),
            inputs: c.channel_builder(inputs).build(),
            terrain: c.channel_builder(terrain).build(),
            faults: c.channel_builder(faults).build(),
            events: c.channel_builder(events).build(),
            context,
        }
    }
}

/// The run's rows turned into messages on [`RunChannels`], with what the messages need to
/// remember: the paths so far and the previous row (to log its changes as events).
pub struct FoxgloveView {
    channels: RunChannels,
    mcap: Option<McapWriterHandle<BufWriter<File>>>,
    live: Option<WebSocketServerHandle>,
    live_address: Option<SocketAddr>,
    path: Vec<Pose>,
    path_desired: Vec<Pose>,
    previous: Option<[f64; Sample::COLUMNS.len()]>,
    rows: u64,
}

impl FoxgloveView {
    /// A view written to `mcap` (a file path) and/or served live on `live`.
    pub fn new(mcap: Option<&Path>, live_on: Option<SocketAddr>) -> io::Result<FoxgloveView> {
        let channels = RunChannels::new();
        let mcap = match mcap {
            None => None,
            Some(path) => {
                // Compressed on this thread: the view has one of its own already.
                let options = McapWriteOptions::new().compression_threads(0);
                let file = BufWriter::new(File::create(path)?);
                let handle = channels
                    .context
                    .mcap_writer_with_options(options)
                    .create(file)
                    .map_err(io::Error::other)?;
                Some(handle)
            }
        };
        let live = match live_on {
            None => None,
            Some(addr) => Some(
                channels
                    .context
                    .websocket_server()
                    .name("skidsim")
                    .bind(addr.ip().to_string(), addr.port())
                    .start_blocking()
                    .map_err(|e| io::Error::other(format!("the live view on {addr}: {e}")))?,
            ),
        };
        Ok(FoxgloveView {
            channels,
            live_address: live_on
                .zip(live.as_ref())
                .map(|(addr, server)| SocketAddr::new(addr.ip(), server.port())),
            mcap,
            live,
            path: Vec::new(),
            path_desired: Vec::new(),
            previous: None,
            rows: 0,
        })
    }

    /// Where the live view listens (its port chosen by the system if `--live` gave 0).
    pub fn live_address(&self) -> Option<SocketAddr> {
        self.live_address
    }

    fn log_row(&mut self, v: &[f64; Sample::COLUMNS.len()]) {
        let c = &self.channels;
        let t = v[T];
        let nanos = sim_nanos(t);
        let stamp = Some(timestamp(nanos));
        let pose = pose_of(v, POSE);
        let desired = pose_of(v, POSE_DESIRED);
        let transform = |child: &str, pose: &Pose| FrameTransform {
            timestamp: stamp,
            parent_frame_id: WORLD.into(),
            child_frame_id: child.into(),
            translation: pose.position,
            rotation: pose.orientation,
        };
        c.tf.log_with_time(
            &FrameTransforms {
                transforms: vec![
                    transform(PLATFORM, &pose),
                    transform(PLATFORM_DESIRED, &desired),
                ],
            },
            nanos,
        );
        let in_world = |pose: &Pose| PoseInFrame {
            timestamp: stamp,
            frame_id: WORLD.into(),
            pose: Some(*pose),
        };
        c.pose.log_with_time(&in_world(&pose), nanos);
        c.pose_desired.log_with_time(&in_world(&desired), nanos);
        let [q1, q2, q1_d, q2_d, dq1, dq2] = ARM.map(|i| v[i]);
        let arm = ArmJoints {
            q1,
            q2,
            q1_d,
            q2_d,
            dq1,
            dq2,
        };
        c.arm.log_with_time(&arm, nanos);
        let [e_x, e_y, e_theta, e_q1, e_q2] = ERRORS.map(|i| v[i]);
        let errors = TrackingErrors {
            e_x,
            e_y,
            e_theta,
            e_q1,
            e_q2,
        };
        c.errors.log_with_time(&errors, nanos);
        let [u1, u2, u_v, tau1, tau2, u1_applied, u2_applied, tau1_applied, tau2_applied] =
            INPUTS.map(|i| v[i]);
        let inputs = Inputs {
            u1,
            u2,
            u_v,
            tau1,
            tau2,
            u1_applied,
            u2_applied,
            tau1_applied,
            tau2_applied,
        };
        c.inputs.log_with_time(&inputs, nanos);
        let [a1, a2, ahat1, ahat2, eps_eta1, eps_eta2, eps_eta3] = TERRAIN_FIELDS.map(|i| v[i]);
        let terrain = Terrain {
            a1,
            a2,
            ahat1,
            ahat2,
            eps_eta1,
            eps_eta2,
            eps_eta3,
        };
        c.terrain.log_with_time(&terrain, nanos);
        c.faults.log_with_time(&Faults::of(v[FAULTS] as u32), nanos);
        for (level, message) in events(self.previous.as_ref(), v) {
            c.events.log_with_time(
                &Log {
                    timestamp: stamp,
                    level: level as i32,
                    message,
                    name: "skidsim".into(),
                    file: String::new(),
                    line: 0,
                },
                nanos,
            );
        }
        if self.rows.is_multiple_of(PATH_STRIDE) {
            self.path.push(pose);
            self.path_desired.push(desired);
            // The first point, then every PATH_MESSAGE_EVERY-th.
            if self.path.len() as u64 % PATH_MESSAGE_EVERY == 1 {
                self.log_paths(stamp, nanos);
            }
        }
        self.previous = Some(*v);
        self.rows += 1;
    }

    fn log_paths(&self, stamp: Option<Timestamp>, nanos: u64) {
        let of = |poses: &[Pose]| PosesInFrame {
            timestamp: stamp,
            frame_id: WORLD.into(),
            poses: poses.to_vec(),
        };
        self.channels.path.log_with_time(&of(&self.path), nanos);
        self.channels
            .path_desired
            .log_with_time(&of(&self.path_desired), nanos);
    }
}

impl RowFile for FoxgloveView {
    fn write(&mut self, rows: &[Row]) -> io::Result<()> {
        for (_, values) in rows {
            self.log_row(values);
        }
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> io::Result<()> {
        // The whole paths, at the time of the last row.
        if let Some(last) = self.previous {
            let nanos = sim_nanos(last[T]);
            self.log_paths(Some(timestamp(nanos)), nanos);
        }
        if let Some(live) = self.live.take() {
            live.stop().wait_blocking();
        }
        match self.mcap.take() {
            Some(mcap) => mcap.close().map(drop).map_err(io::Error::other),
            None => Ok(()),
        }
    }
}

/// Simulated time in nanoseconds (a run starts at t = 0, so its times are small positive
/// numbers: Foxglove shows them as seconds since the epoch, i.e. the run's own clock).
fn sim_nanos(t: f64) -> u64 {
    (t * 1e9).round().max(0.0) as u64
}

fn timestamp(nanos: u64) -> Timestamp {
    Timestamp::new(
        (nanos / 1_000_000_000) as u32,
        (nanos % 1_000_000_000) as u32,
    )
}

/// The pose (x, y, θ) of `columns` in the plane: a rotation by θ about z.
fn pose_of(v: &[f64; Sample::COLUMNS.len()], [x, y, theta]: [usize; 3]) -> Pose {
    let half = v[theta] / 2.0;
    Pose {
        position: Some(Vector3 {
            x: v[x],
            y: v[y],
            z: 0.0,
        }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: half.sin(),
            w: half.cos(),
        }),
    }
}

/// What changed from the previous row to this one (at the first row: the terrain and the faults
/// the run starts with): the terrain, the disturbance, faults that began and faults that ended.
fn events(
    previous: Option<&[f64; Sample::COLUMNS.len()]>,
    v: &[f64; Sample::COLUMNS.len()],
) -> Vec<(Level, String)> {
    let mut out = Vec::new();
    let changed = |cols: &[usize]| match previous {
        None => true,
        Some(p) => cols.iter().any(|&i| p[i].to_bits() != v[i].to_bits()),
    };
    if changed(&TERRAIN) {
        out.push((
            Level::Info,
            format!("terrain: a1 = {}, a2 = {}", v[TERRAIN[0]], v[TERRAIN[1]]),
        ));
    }
    if changed(&DISTURBANCE) && (previous.is_some() || DISTURBANCE.iter().any(|&i| v[i] != 0.0)) {
        out.push((
            Level::Info,
            format!(
                "disturbance: eps = ({}, {}, {})",
                v[DISTURBANCE[0]], v[DISTURBANCE[1]], v[DISTURBANCE[2]]
            ),
        ));
    }
    let before = previous.map_or(0, |p| p[FAULTS] as u32);
    let now = v[FAULTS] as u32;
    for (bit, kind, target) in flags::FAULTS {
        let name = match target {
            "" => kind.to_string(),
            _ => format!("{kind} ({target})"),
        };
        match (before & bit != 0, now & bit != 0) {
            (false, true) => out.push((Level::Warning, format!("fault injected: {name}"))),
            (true, false) => out.push((Level::Info, format!("fault cleared, restored: {name}"))),
            _ => {}
        }
    }
    out
}
