//! Scenario files (TOML): everything that defines a run, validated into a
//! [`skidsim_model::scenario::Scenario`].
//!
//! Unknown and missing keys are rejected by the parser with the key's name; every value is then
//! checked against its allowed range (`skidsim_model::limits`), and the message names the key,
//! the value and the range. Times in seconds become steps once, here, by `step = round(t / dt)`
//! (half away from zero).

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use skidsim_model::controller::{FrictionEstimate, Gains};
use skidsim_model::events::{Event, ScheduledEvent};
use skidsim_model::faults::{Fault, FaultTable};
use skidsim_model::limits::{
    out_of_range, MAX_DT, MAX_DURATION, MAX_FORCE, MAX_FRICTION, MAX_GAIN, MAX_POSITION, MAX_SIGMA,
    MAX_SPEED, MAX_SUBSTEPS,
};
use skidsim_model::noise::{NoiseChannel, NoiseSpec};
use skidsim_model::scenario::{step_of, Scenario};
use skidsim_model::state::State;
use skidsim_model::terrain::Friction;
use skidsim_model::trajectory::{Path as TrajectoryPath, Piece, SegmentSpec, Trajectory};
use skidsim_model::{Vec5, Vec7};

/// A scenario file that could not be read, parsed or validated.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioError {
    /// The offending key (dotted path), or empty for a syntax error.
    pub key: String,
    pub message: String,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.key.is_empty() {
            write!(f, "{}", self.message)
        } else {
            write!(f, "`{}`: {}", self.key, self.message)
        }
    }
}

impl std::error::Error for ScenarioError {}

fn err(key: impl Into<String>, message: impl Into<String>) -> ScenarioError {
    ScenarioError {
        key: key.into(),
        message: message.into(),
    }
}

/// A `[[faults]]` table's fault and its start in seconds, checked apart from the scenario's
/// clock; `key` names the table in the errors.
fn fault_of(f: &FaultTable, key: &str) -> Result<(Fault, f64), ScenarioError> {
    let fault = f
        .fault()
        .map_err(|e| err(format!("{key}.{}", e.field), e.message))?;
    let from = f.from.ok_or_else(|| {
        err(
            format!("{key}.from"),
            "missing: a fault needs from (its start, in s)",
        )
    })?;
    Ok((fault, from))
}

/// Checks one `[[faults]]` table given as JSON, as a scenario file would give it, apart from
/// its scenario (whose clock and length its times are checked against when the scenario is
/// read): for a client that builds scenarios, so that a wrong table fails before any run. The
/// errors name the table's fields under `key`.
pub fn check_fault_table(json: &str, key: &str) -> Result<(), ScenarioError> {
    let table: FaultTable = serde_json::from_str(json).map_err(|e| {
        // Where in the JSON text is no help to whoever wrote the table in another form.
        let why = e.to_string();
        let why = why
            .rsplit_once(" at line ")
            .map_or(why.as_str(), |(w, _)| w);
        err(key, format!("not a fault table: {why}"))
    })?;
    let (_, from) = fault_of(&table, key)?;
    if !from.is_finite() || from < 0.0 {
        return Err(err(
            format!("{key}.from"),
            format!("{from} s: a fault starts at a finite time >= 0"),
        ));
    }
    match table.to {
        Some(to) if !to.is_finite() || to <= from => Err(err(
            format!("{key}.to"),
            format!("{to} s must be after from = {from} s"),
        )),
        _ => Ok(()),
    }
}

/// The TOML text of a scenario document given as JSON (a client's scenario, parsed and changed:
/// a campaign's case, a run made shorter): the one writer of scenario files, whose values read
/// back exactly (floats in their shortest exact form).
pub fn to_toml(json: &str) -> Result<String, ScenarioError> {
    let document: toml::Table =
        serde_json::from_str(json).map_err(|e| err("", format!("not a scenario document: {e}")))?;
    toml::to_string(&document).map_err(|e| err("", format!("cannot be written as TOML: {e}")))
}

/// The file as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioFile {
    name: String,
    #[serde(default)]
    description: String,
    duration: f64,
    dt: f64,
    substeps: i64,
    initial: InitialFile,
    controller: ControllerFile,
    trajectory: TrajectoryFile,
    terrain: Vec<TerrainFile>,
    #[serde(default)]
    disturbance: Vec<DisturbanceFile>,
    #[serde(default)]
    noise: NoiseFile,
    /// `[[faults]]`: each a [`FaultTable`] with `from` and an optional `to`.
    #[serde(default)]
    faults: Vec<FaultTable>,
    /// Seconds between coordinated checkpoints of a distributed run (0: none).
    #[serde(default = "default_checkpoint_every")]
    checkpoint_every: f64,
    #[serde(default)]
    components: ComponentsFile,
}

/// `[components]`: Python classes or FMI units that take the place of a role's service
/// (docs/components.md).
#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct ComponentsFile {
    controller: Option<String>,
    plant: Option<String>,
    trajectory: Option<String>,
    #[serde(default)]
    fmu: FmuMappingsFile,
}

/// `[components.fmu.ROLE]`: how a unit in a role's place maps to the role's inputs, outputs
/// and parameters. The host (`skidsim.fmu`) checks the names against the unit and the role;
/// here only the form is.
#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct FmuMappingsFile {
    controller: Option<FmuMappingFile>,
    plant: Option<FmuMappingFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FmuMappingFile {
    /// The role's input → the unit's variable.
    #[serde(default)]
    inputs: BTreeMap<String, String>,
    /// The role's output → the unit's variable.
    #[serde(default)]
    outputs: BTreeMap<String, String>,
    /// The unit's parameter → its value.
    #[serde(default)]
    parameters: BTreeMap<String, toml::Value>,
}

impl FmuMappingFile {
    fn validate(&self, role: &str) -> Result<(), ScenarioError> {
        let key = |table: &str, name: &str| format!("components.fmu.{role}.{table}.{name}");
        for (table, map) in [("inputs", &self.inputs), ("outputs", &self.outputs)] {
            if let Some((name, _)) = map.iter().find(|(_, var)| var.is_empty()) {
                return Err(err(key(table, name), "names no variable of the unit"));
            }
        }
        for (name, value) in &self.parameters {
            match value {
                toml::Value::Float(_)
                | toml::Value::Integer(_)
                | toml::Value::Boolean(_)
                | toml::Value::String(_) => {}
                other => {
                    return Err(err(
                        key("parameters", name),
                        format!(
                            "takes a number, a boolean or a string, not this {}",
                            other.type_str()
                        ),
                    ))
                }
            }
        }
        Ok(())
    }
}

impl ComponentsFile {
    fn validate(&self) -> Result<Components, ScenarioError> {
        let spec = |role: &str, given: &Option<String>| {
            given
                .as_deref()
                .map(|s| ComponentSpec::parse(s).map_err(|e| err(format!("components.{role}"), e)))
                .transpose()
        };
        for (role, mapping) in [
            ("controller", &self.fmu.controller),
            ("plant", &self.fmu.plant),
        ] {
            mapping.as_ref().map_or(Ok(()), |m| m.validate(role))?;
        }
        Ok(Components {
            controller: spec("controller", &self.controller)?,
            plant: spec("plant", &self.plant)?,
            trajectory: spec("trajectory", &self.trajectory)?,
        })
    }
}

/// A component: `FILE.py:CLASS`, the class `CLASS` of the Python file `FILE.py`, or `FILE.fmu`,
/// an FMI co-simulation unit (no class).
#[derive(Clone, Debug, PartialEq)]
pub struct ComponentSpec {
    pub file: PathBuf,
    pub class: Option<String>,
}

impl ComponentSpec {
    /// `FILE.py:CLASS`, the class a Python identifier, or `FILE.fmu` (the file is not looked at
    /// here).
    pub fn parse(text: &str) -> Result<ComponentSpec, String> {
        if text.ends_with(".fmu") {
            return Ok(ComponentSpec {
                file: PathBuf::from(text),
                class: None,
            });
        }
        let shape = || format!("`{text}` is not FILE.py:CLASS nor FILE.fmu");
        let (file, class) = text.rsplit_once(':').ok_or_else(shape)?;
        let identifier = class
            .chars()
            .next()
            .is_some_and(|c| c.is_alphabetic() || c == '_')
            && class.chars().all(|c| c.is_alphanumeric() || c == '_');
        if !file.ends_with(".py") || !identifier {
            return Err(shape());
        }
        Ok(ComponentSpec {
            file: PathBuf::from(file),
            class: Some(class.to_string()),
        })
    }
}

impl fmt::Display for ComponentSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.class {
            Some(class) => write!(f, "{}:{class}", self.file.display()),
            None => write!(f, "{}", self.file.display()),
        }
    }
}

/// The components a scenario names, by role.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Components {
    pub controller: Option<ComponentSpec>,
    pub plant: Option<ComponentSpec>,
    pub trajectory: Option<ComponentSpec>,
}

/// The components a scenario file names, their files relative to the scenario file's folder;
/// errors name the file.
pub fn components(path: &Path) -> Result<Components, ScenarioError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| err("", format!("cannot read {}: {e}", path.display())))?;
    let file: ScenarioFile =
        toml::from_str(&text).map_err(|e| err("", e.to_string().trim_end().to_string()))?;
    let mut components = file.components.validate().map_err(|e| ScenarioError {
        message: format!("{}: {}", path.display(), e.message),
        ..e
    })?;
    let dir = path.parent().unwrap_or(Path::new(""));
    for c in [
        &mut components.controller,
        &mut components.plant,
        &mut components.trajectory,
    ]
    .into_iter()
    .flatten()
    {
        c.file = dir.join(&c.file);
    }
    Ok(components)
}

/// A checkpoint every 10 simulated seconds: ten cuts in the paper's run, each a pause of about
/// one round trip to the time-master, so recovery costs at most 10 s of recomputation.
fn default_checkpoint_every() -> f64 {
    10.0
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct InitialFile {
    q: [f64; 7],
    zeta: [f64; 5],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ControllerFile {
    kd: [f64; 5],
    k: [f64; 5],
    k1: f64,
    k2: f64,
    kx: f64,
    lambda: [f64; 2],
    ahat: AhatFile,
}

#[derive(Deserialize)]
#[serde(
    untagged,
    expecting = "`controller.ahat` must be [a1, a2] (two numbers) or \"exact\""
)]
enum AhatFile {
    Fixed([f64; 2]),
    Named(String),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TrajectoryFile {
    arm: [f64; 2],
    segments: Vec<SegmentFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SegmentFile {
    from: f64,
    kind: String,
    start: Option<[f64; 2]>,
    velocity: Option<[f64; 2]>,
    center: Option<[f64; 2]>,
    rate: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TerrainFile {
    from: f64,
    a: [f64; 2],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DisturbanceFile {
    from: f64,
    to: Option<f64>,
    force: [f64; 3],
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct NoiseFile {
    eta1: Option<NoiseChannelFile>,
    eta2: Option<NoiseChannelFile>,
    eta3r: Option<NoiseChannelFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NoiseChannelFile {
    sigma: f64,
    seed: u64,
    from: Option<f64>,
    to: Option<f64>,
}

fn check_range(key: &str, value: f64, lo: f64, hi: f64, unit: &str) -> Result<(), ScenarioError> {
    match out_of_range(value, lo, hi, unit) {
        None => Ok(()),
        Some(why) => Err(err(key, why)),
    }
}

fn check_all(key: &str, values: &[f64], lo: f64, hi: f64, unit: &str) -> Result<(), ScenarioError> {
    values
        .iter()
        .enumerate()
        .try_for_each(|(i, &v)| check_range(&format!("{key}[{i}]"), v, lo, hi, unit))
}

/// Reads and validates a scenario file; errors name the file.
pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| err("", format!("cannot read {}: {e}", path.display())))?;
    parse(&text).map_err(|e| ScenarioError {
        message: format!("{}: {}", path.display(), e.message),
        ..e
    })
}

/// Parses and validates scenario text.
pub fn parse(text: &str) -> Result<Scenario, ScenarioError> {
    let file: ScenarioFile =
        toml::from_str(text).map_err(|e| err("", e.to_string().trim_end().to_string()))?;
    file.validate()
}

impl ScenarioFile {
    fn validate(self) -> Result<Scenario, ScenarioError> {
        if self.name.trim().is_empty() {
            return Err(err("name", "must not be empty"));
        }
        self.components.validate()?;
        // dt > 0 strictly: checked on its own so that the message shows (0, MAX_DT], not the
        // smallest positive float.
        if !(self.dt.is_finite() && self.dt > 0.0 && self.dt <= MAX_DT) {
            return Err(err(
                "dt",
                format!("{} is out of range: allowed (0, {MAX_DT}] s", self.dt),
            ));
        }
        check_range("duration", self.duration, self.dt, MAX_DURATION, " s")?;
        let steps = step_of(self.duration, self.dt);
        if (steps as f64 * self.dt - self.duration).abs() > 1e-9 * self.duration {
            return Err(err(
                "duration",
                format!(
                    "{} s is not a whole number of steps of dt = {} s",
                    self.duration, self.dt
                ),
            ));
        }
        if !(1..=MAX_SUBSTEPS).contains(&self.substeps) {
            return Err(err(
                "substeps",
                format!(
                    "{} is out of range: allowed 1 to {MAX_SUBSTEPS}",
                    self.substeps
                ),
            ));
        }
        // Times after the end are allowed (they never apply), so a run can be shortened by
        // changing its duration alone.
        let time = |key: &str, t: f64| -> Result<u64, ScenarioError> {
            check_range(key, t, 0.0, MAX_DURATION, " s")?;
            Ok(step_of(t, self.dt))
        };
        let checkpoint_every = time("checkpoint_every", self.checkpoint_every)?;
        if self.checkpoint_every > 0.0 && checkpoint_every == 0 {
            return Err(err(
                "checkpoint_every",
                format!(
                    "{} s is shorter than one step of dt = {} s (0 switches checkpoints off)",
                    self.checkpoint_every, self.dt
                ),
            ));
        }

        check_all(
            "initial.q",
            &self.initial.q,
            -MAX_POSITION,
            MAX_POSITION,
            "",
        )?;
        check_all(
            "initial.zeta",
            &self.initial.zeta,
            -MAX_SPEED,
            MAX_SPEED,
            "",
        )?;
        let initial = State {
            q: Vec7::from(self.initial.q),
            zeta: Vec5::from(self.initial.zeta),
        };

        let c = &self.controller;
        check_all("controller.kd", &c.kd, 0.0, MAX_GAIN, "")?;
        check_all("controller.k", &c.k, 0.0, MAX_GAIN, "")?;
        check_range("controller.k1", c.k1, 0.0, MAX_GAIN, "")?;
        check_range("controller.k2", c.k2, 0.0, MAX_GAIN, "")?;
        check_range("controller.kx", c.kx, 0.0, MAX_GAIN, "")?;
        check_all("controller.lambda", &c.lambda, 0.0, MAX_GAIN, "")?;
        let gains = Gains {
            kd: c.kd,
            k: c.k,
            k1: c.k1,
            k2: c.k2,
            kx: c.kx,
            lambda: c.lambda,
        };
        let estimate = match &c.ahat {
            AhatFile::Fixed(a) => {
                check_all("controller.ahat", a, 0.0, MAX_FRICTION, "")?;
                FrictionEstimate::Fixed(Friction::new(a[0], a[1]))
            }
            AhatFile::Named(n) if n == "exact" => FrictionEstimate::Exact,
            AhatFile::Named(n) => {
                return Err(err(
                    "controller.ahat",
                    format!("\"{n}\" is not allowed: give [a1, a2] or \"exact\""),
                ));
            }
        };

        let segments = self.segments(&time)?;
        check_all(
            "trajectory.arm",
            &self.trajectory.arm,
            -std::f64::consts::TAU,
            std::f64::consts::TAU,
            " rad",
        )?;

        let mut events = Vec::new();
        let mut initial_friction = None;
        let mut last_step = None;
        for (i, t) in self.terrain.iter().enumerate() {
            let key = format!("terrain[{i}]");
            let step = time(&format!("{key}.from"), t.from)?;
            check_all(&format!("{key}.a"), &t.a, 0.0, MAX_FRICTION, "")?;
            if last_step.is_some_and(|s| step <= s) {
                return Err(err(
                    format!("{key}.from"),
                    "terrain changes must be in increasing order of time",
                ));
            }
            last_step = Some(step);
            let a = Friction::new(t.a[0], t.a[1]);
            if i == 0 {
                if step != 0 {
                    return Err(err(
                        format!("{key}.from"),
                        "the first terrain entry gives the terrain at the start: from = 0",
                    ));
                }
                initial_friction = Some(a);
            } else {
                events.push(ScheduledEvent {
                    step,
                    event: Event::Terrain(a),
                });
            }
        }
        let initial_friction = initial_friction.ok_or_else(|| {
            err(
                "terrain",
                "needs at least one entry, the terrain at from = 0",
            )
        })?;

        for (i, d) in self.disturbance.iter().enumerate() {
            let key = format!("disturbance[{i}]");
            check_all(
                &format!("{key}.force"),
                &d.force,
                -MAX_FORCE,
                MAX_FORCE,
                " N",
            )?;
            let from = time(&format!("{key}.from"), d.from)?;
            events.push(ScheduledEvent {
                step: from,
                event: Event::Disturbance(d.force),
            });
            if let Some(to) = d.to {
                let to_step = time(&format!("{key}.to"), to)?;
                if to_step <= from {
                    return Err(err(
                        format!("{key}.to"),
                        format!("{to} s must be after from = {} s", d.from),
                    ));
                }
                events.push(ScheduledEvent {
                    step: to_step,
                    event: Event::Disturbance([0.0; 3]),
                });
            }
        }

        for (channel, spec) in NoiseChannel::ALL.into_iter().zip([
            &self.noise.eta1,
            &self.noise.eta2,
            &self.noise.eta3r,
        ]) {
            let Some(n) = spec else { continue };
            let key = format!("noise.{}", channel.name());
            check_range(&format!("{key}.sigma"), n.sigma, 0.0, MAX_SIGMA, "")?;
            let from = time(&format!("{key}.from"), n.from.unwrap_or(0.0))?;
            events.push(ScheduledEvent {
                step: from,
                event: Event::Noise {
                    channel,
                    spec: NoiseSpec {
                        sigma: n.sigma,
                        seed: n.seed,
                    },
                },
            });
            if let Some(to) = n.to {
                let to_step = time(&format!("{key}.to"), to)?;
                if to_step <= from {
                    return Err(err(
                        format!("{key}.to"),
                        format!("{to} s must be after from = {} s", n.from.unwrap_or(0.0)),
                    ));
                }
                events.push(ScheduledEvent {
                    step: to_step,
                    event: Event::Noise {
                        channel,
                        spec: NoiseSpec {
                            sigma: 0.0,
                            seed: n.seed,
                        },
                    },
                });
            }
        }
        self.faults(&time, &mut events)?;
        // At one step, a fault's end comes before what starts there, so that a fault may follow
        // another of its slot directly; otherwise the file's order.
        events.sort_by_key(|e| (e.step, !matches!(e.event, Event::ClearFault(_))));

        Ok(Scenario {
            name: self.name,
            description: self.description,
            steps,
            dt: self.dt,
            substeps: self.substeps as u32,
            initial,
            gains,
            estimate,
            initial_friction,
            arm_reference: self.trajectory.arm,
            segments,
            events,
            checkpoint_every,
        })
    }

    /// The `[[faults]]` as events: the fault at `from`, its clear at `to`. Two faults of one
    /// slot must not overlap (the later would replace the earlier, and the earlier's end clear
    /// the later).
    fn faults(
        &self,
        time: &dyn Fn(&str, f64) -> Result<u64, ScenarioError>,
        events: &mut Vec<ScheduledEvent>,
    ) -> Result<(), ScenarioError> {
        let mut intervals = Vec::new();
        for (i, f) in self.faults.iter().enumerate() {
            let key = format!("faults[{i}]");
            let (fault, from_t) = fault_of(f, &key)?;
            let from = time(&format!("{key}.from"), from_t)?;
            let to = match f.to {
                Some(to_t) => {
                    let to = time(&format!("{key}.to"), to_t)?;
                    if to <= from {
                        return Err(err(
                            format!("{key}.to"),
                            format!("{to_t} s must be after from = {from_t} s"),
                        ));
                    }
                    Some(to)
                }
                None => None,
            };
            let slot = fault.slot();
            if let Some(j) = intervals
                .iter()
                .position(|&(s, a, b): &(_, u64, Option<u64>)| {
                    s == slot && from < b.unwrap_or(u64::MAX) && a < to.unwrap_or(u64::MAX)
                })
            {
                return Err(err(
                    format!("{key}.from"),
                    format!(
                        "overlaps faults[{j}], a {} fault on the same target",
                        slot.kind()
                    ),
                ));
            }
            intervals.push((slot, from, to));
            events.push(ScheduledEvent {
                step: from,
                event: Event::Fault(fault),
            });
            if let Some(to) = to {
                events.push(ScheduledEvent {
                    step: to,
                    event: Event::ClearFault(slot),
                });
            }
        }
        Ok(())
    }

    fn segments(
        &self,
        time: &dyn Fn(&str, f64) -> Result<u64, ScenarioError>,
    ) -> Result<Vec<SegmentSpec>, ScenarioError> {
        if self.trajectory.segments.is_empty() {
            return Err(err("trajectory.segments", "needs at least one segment"));
        }
        let mut specs: Vec<SegmentSpec> = Vec::new();
        for (i, s) in self.trajectory.segments.iter().enumerate() {
            let key = format!("trajectory.segments[{i}]");
            let from_step = time(&format!("{key}.from"), s.from)?;
            if i == 0 && from_step != 0 {
                return Err(err(
                    format!("{key}.from"),
                    "the first segment starts at from = 0",
                ));
            }
            if specs.last().is_some_and(|p| from_step <= p.from_step) {
                return Err(err(
                    format!("{key}.from"),
                    "segments must start in increasing order of time",
                ));
            }
            if let Some(p) = s.start {
                check_all(
                    &format!("{key}.start"),
                    &p,
                    -MAX_POSITION,
                    MAX_POSITION,
                    " m",
                )?;
            } else if i == 0 {
                return Err(err(
                    format!("{key}.start"),
                    "missing: the first segment needs a start point",
                ));
            }
            let forbid = |name: &str, present: bool| {
                if present {
                    Err(err(
                        format!("{key}.{name}"),
                        format!("not allowed for kind = \"{}\"", s.kind),
                    ))
                } else {
                    Ok(())
                }
            };
            let piece = match s.kind.as_str() {
                "line" => {
                    forbid("center", s.center.is_some())?;
                    forbid("rate", s.rate.is_some())?;
                    let v = s.velocity.ok_or_else(|| {
                        err(
                            format!("{key}.velocity"),
                            "missing: a line needs velocity = [vx, vy] in m/s",
                        )
                    })?;
                    check_all(
                        &format!("{key}.velocity"),
                        &v,
                        -MAX_SPEED,
                        MAX_SPEED,
                        " m/s",
                    )?;
                    if v[0] == 0.0 && v[1] == 0.0 {
                        return Err(err(
                            format!("{key}.velocity"),
                            "must not be zero: the heading reference needs motion",
                        ));
                    }
                    Piece::Line { velocity: v }
                }
                "arc" => {
                    forbid("velocity", s.velocity.is_some())?;
                    let center = s.center.ok_or_else(|| {
                        err(
                            format!("{key}.center"),
                            "missing: an arc needs center = [x, y] in m",
                        )
                    })?;
                    check_all(
                        &format!("{key}.center"),
                        &center,
                        -MAX_POSITION,
                        MAX_POSITION,
                        " m",
                    )?;
                    let rate = s.rate.ok_or_else(|| {
                        err(
                            format!("{key}.rate"),
                            "missing: an arc needs rate (rad/s, > 0 counter-clockwise)",
                        )
                    })?;
                    check_range(
                        &format!("{key}.rate"),
                        rate,
                        -MAX_SPEED,
                        MAX_SPEED,
                        " rad/s",
                    )?;
                    if rate == 0.0 {
                        return Err(err(format!("{key}.rate"), "must not be zero"));
                    }
                    Piece::Arc { center, rate }
                }
                other => {
                    return Err(err(
                        format!("{key}.kind"),
                        format!("\"{other}\" is not a segment kind: allowed \"line\", \"arc\""),
                    ))
                }
            };
            specs.push(SegmentSpec {
                from_step,
                from_time: s.from,
                start: s.start,
                piece,
            });
        }
        // Arcs need a start point off their centre (radius > 0).
        let path = TrajectoryPath::new(&specs);
        let traj = Trajectory::new(path, self.trajectory.arm, self.dt);
        for (i, spec) in specs.iter().enumerate() {
            if let Piece::Arc { center, .. } = spec.piece {
                let r = traj.reference(spec.from_step);
                if (r.x_d - center[0]).hypot(r.y_d - center[1]) < 1e-9 {
                    return Err(err(
                        format!("trajectory.segments[{i}].center"),
                        "the arc starts at its centre: its radius would be 0",
                    ));
                }
            }
        }
        Ok(specs)
    }
}
