//! The `inject` and `status` queryables' payloads: JSON, so that any client (the Python package,
//! a shell with a Zenoh tool) can submit events and read a run's state without this crate.
//!
//! A request names the event and, optionally, when it applies: `at_time` in seconds (converted
//! once to the step round(t / dt), half away from zero) or `at_step`; without either, the master
//! places it at the first step not yet granted and says which.
//!
//! ```json
//! {"event": {"terrain": {"a1": 0.6, "a2": 0.4}}, "at_time": 40.0}
//! {"event": {"noise": {"channel": "eta1", "sigma": 0.1, "seed": 61}}, "at_step": 0}
//! {"event": {"disturbance": {"force": [0.0, 0.0, 50.0]}}}
//! {"event": {"fault": {"kind": "link-loss", "link": "state", "probability": 0.05, "seed": 7}}, "at_time": 50.0}
//! {"event": {"clear_fault": {"kind": "link-loss", "link": "state"}}, "at_time": 60.0}
//! ```
//! A fault is written as a scenario file's `[[faults]]` table without `from` and `to`
//! ([`skidsim_model::faults::FaultTable`]): `kind` and the kind's parameters,
//! - `link-delay`: `link` ("state" or "control"), `steps`;
//! - `link-loss`: `link`, `probability`, `seed`;
//! - `sensor-stuck`: `measurement` ("x", "y", "theta", "phi1", "phi2", "q1", "q2", "eta1",
//!   "eta2", "eta3", "dq1", "dq2");
//! - `sensor-bias`: `measurement`, `bias`; `sensor-noise`: `measurement`, `sigma`, `seed`;
//! - `saturation`: `limit` [N m]; `drive-loss`: `side` ("left" or "right");
//! - `joint-limit`: `joint` (1 or 2), `limit` [N m].
//!
//! It lasts until a `clear_fault` of its kind and target (the same table with the target alone)
//! or the end of the run.
//!
//! The reply is `{"accepted": true, "step": 40000, "time": 40.0}` or
//! `{"accepted": false, "kind": "...", "error": "..."}` with kind one of `malformed`,
//! `unknown_target`, `invalid`, `past`, `after_end`, `not_running`.

use serde::{Deserialize, Serialize};
use skidsim_model::events::{Event, ScheduledEvent};

use crate::wire::{Lost, Report};
use skidsim_model::faults::FaultTable;
use skidsim_model::noise::{NoiseChannel, NoiseSpec};
use skidsim_model::terrain::Friction;

/// An event as a client writes it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum EventSpec {
    /// True terrain friction from the step on.
    Terrain { a1: f64, a2: f64 },
    /// ε on the platform rows from the step on (zero to end it).
    Disturbance { force: [f64; 3] },
    /// A noise channel's σ and seed from the step on (σ = 0 switches it off).
    Noise {
        channel: NoiseChannel,
        sigma: f64,
        seed: u64,
    },
    /// A fault from the step on, as a scenario's `[[faults]]` table without `from` and `to`.
    Fault(FaultTable),
    /// Ends the fault of a kind and target from the step on.
    ClearFault(FaultTable),
}

impl EventSpec {
    /// The event, or why the request's fault table does not describe one.
    pub fn to_event(&self) -> Result<Event, String> {
        let table = |t: &FaultTable| {
            if t.from.is_some() || t.to.is_some() {
                Err(
                    "from and to are for scenario files: give at_time or at_step, and end a \
                     fault with clear_fault"
                        .to_string(),
                )
            } else {
                Ok(())
            }
        };
        Ok(match self {
            EventSpec::Terrain { a1, a2 } => Event::Terrain(Friction::new(*a1, *a2)),
            EventSpec::Disturbance { force } => Event::Disturbance(*force),
            EventSpec::Noise {
                channel,
                sigma,
                seed,
            } => Event::Noise {
                channel: *channel,
                spec: NoiseSpec {
                    sigma: *sigma,
                    seed: *seed,
                },
            },
            EventSpec::Fault(t) => {
                table(t)?;
                Event::Fault(t.fault().map_err(|e| format!("fault.{e}"))?)
            }
            EventSpec::ClearFault(t) => {
                table(t)?;
                Event::ClearFault(t.slot().map_err(|e| format!("clear_fault.{e}"))?)
            }
        })
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InjectRequest {
    pub event: EventSpec,
    #[serde(default)]
    pub at_time: Option<f64>,
    #[serde(default)]
    pub at_step: Option<u64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InjectReply {
    pub accepted: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub step: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub time: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kind: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl InjectReply {
    /// The reply to an injection placed at `step`.
    pub fn accepted(step: u64, dt: f64) -> Self {
        InjectReply {
            accepted: true,
            step: Some(step),
            time: Some(step as f64 * dt),
            kind: None,
            error: None,
        }
    }

    /// A refusal of `kind` (`malformed`, `unknown_target`, `invalid`, `past`, `after_end`,
    /// `not_running`).
    pub fn refused(kind: &str, error: impl Into<String>) -> Self {
        InjectReply {
            accepted: false,
            step: None,
            time: None,
            kind: Some(kind.into()),
            error: Some(error.into()),
        }
    }
}

/// Parses and validates an injection request: the step it asks for (none: the first not yet
/// granted) and its event, or the refusal to reply.
pub fn parse_inject(payload: &[u8], dt: f64) -> Result<(Option<u64>, Event), InjectReply> {
    let request: InjectRequest = serde_json::from_slice(payload).map_err(|e| {
        let text = e.to_string();
        // A number where one belongs, but out of its type's range (a negative or huge step, a
        // fraction for a count) is a value refused, not a request misunderstood.
        let numeric = [
            "invalid value: integer",
            "invalid type: floating point",
            "out of range",
        ];
        let kind = if text.contains("unknown variant") {
            "unknown_target"
        } else if numeric.iter().any(|n| text.contains(n)) {
            "invalid"
        } else {
            "malformed"
        };
        InjectReply::refused(kind, format!("inject request not understood: {text}"))
    })?;
    let event = request
        .event
        .to_event()
        .map_err(|why| InjectReply::refused("invalid", why))?;
    event
        .validate()
        .map_err(|why| InjectReply::refused("invalid", why))?;
    let at = match (request.at_time, request.at_step) {
        (Some(_), Some(_)) => {
            return Err(InjectReply::refused(
                "malformed",
                "give at_time or at_step, not both",
            ))
        }
        (Some(t), None) if !t.is_finite() || t < 0.0 => {
            return Err(InjectReply::refused(
                "invalid",
                format!("at_time = {t} must be a finite time >= 0 s"),
            ))
        }
        (Some(t), None) => Some((t / dt).round() as u64),
        (None, step) => step,
    };
    Ok((at, event))
}

/// The `status` queryable's reply.
#[derive(Clone, Debug, Serialize)]
pub struct Status<'a> {
    pub run: &'a str,
    /// "barrier", "running", "recovering", "restoring", "finished" or "failed".
    pub phase: &'static str,
    pub failure: Option<&'a str>,
    /// One more after each restore from a checkpoint.
    pub epoch: u64,
    /// The participants lost and not yet replaced.
    pub lost: Vec<Lost>,
    pub steps: u64,
    pub dt: f64,
    /// Steps below this are granted.
    pub granted: u64,
    pub participants: Vec<Report>,
    pub events: &'a [ScheduledEvent],
}
