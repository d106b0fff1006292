//! Wire types: every message is a [`Header`] (protocol version, run id, source, step) followed
//! by its body, both bincode-encoded (standard configuration, with an allocation limit so a
//! hostile length prefix cannot make a decoder allocate without bound).
//!
//! The header is decoded first, so a message from another protocol version is refused with both
//! versions named rather than misread.
//!
//! A message is accepted in exactly one encoding, the one [`encode`] writes: bincode would also
//! read integers in wider varint forms than needed, which the decoders refuse, so that whatever
//! decodes re-encodes to the same bytes. The Python client encodes and decodes with this codec
//! too, through its binding (`clients/python/native`).

use serde::{de::DeserializeOwned, Deserialize, Serialize};
use skidsim_model::controller::ControllerOutput;
use skidsim_model::events::ScheduledEvent;
use skidsim_model::plant::Environment;
use skidsim_model::state::State;
use skidsim_model::trajectory::Reference;

use crate::seal::KeyBytes;

/// The protocol version this build speaks; a peer with another is refused.
pub const PROTOCOL_VERSION: u32 = 3;

/// Largest message a decoder accepts (and so the most it can allocate).
pub const MAX_MESSAGE_BYTES: usize = 1 << 20;

fn config() -> bincode::config::Configuration<
    bincode::config::LittleEndian,
    bincode::config::Varint,
    bincode::config::Limit<MAX_MESSAGE_BYTES>,
> {
    bincode::config::standard().with_limit::<MAX_MESSAGE_BYTES>()
}

/// The envelope every message starts with.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    pub protocol: u32,
    pub run: String,
    /// The sending participant's name.
    pub source: String,
    /// The step the message belongs to (0 where it has none).
    pub step: u64,
    /// The run's epoch the sender is in: 0 from the start, one more after each restore from a
    /// checkpoint, so a message sent before a restore is told from one sent after it.
    pub epoch: u64,
}

/// A [`Header`] with its names borrowed, encoded and decoded alike: samples are sent and read
/// without copying the run id and the source.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct HeaderRef<'a> {
    pub protocol: u32,
    pub run: &'a str,
    pub source: &'a str,
    pub step: u64,
    pub epoch: u64,
}

impl From<HeaderRef<'_>> for Header {
    fn from(h: HeaderRef<'_>) -> Self {
        Header {
            protocol: h.protocol,
            run: h.run.to_string(),
            source: h.source.to_string(),
            step: h.step,
            epoch: h.epoch,
        }
    }
}

impl<'a> From<&'a Header> for HeaderRef<'a> {
    fn from(h: &'a Header) -> Self {
        HeaderRef {
            protocol: h.protocol,
            run: &h.run,
            source: &h.source,
            step: h.step,
            epoch: h.epoch,
        }
    }
}

/// Why a message was not accepted.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("malformed message: {0}")]
    Malformed(String),
    #[error("message of {0} bytes exceeds the limit of {MAX_MESSAGE_BYTES} bytes")]
    TooLarge(usize),
    #[error("protocol version {got} from `{sender}`, this participant speaks {PROTOCOL_VERSION}")]
    Version { got: u32, sender: String },
    #[error("message for run `{got}` from `{sender}` on this run's key")]
    WrongRun { got: String, sender: String },
    #[error("{0} trailing bytes after the message")]
    Trailing(usize),
    #[error("{0} in a non-canonical encoding (an integer in a wider varint form than needed)")]
    NonCanonical(&'static str),
    /// Its tag is not its claimed sender's ([`crate::seal`]).
    #[error("not sealed by its sender's key (forged, replayed from elsewhere, or from a replaced instance)")]
    Unauthenticated,
    #[error("from `{0}`, which holds no key of this run")]
    UnknownSender(String),
}

/// A bincode writer that only counts the bytes written.
struct Count(usize);

impl bincode::enc::write::Writer for Count {
    fn write(&mut self, bytes: &[u8]) -> Result<(), bincode::error::EncodeError> {
        self.0 += bytes.len();
        Ok(())
    }
}

/// Whether `value`, decoded from all of `bytes`, encodes to exactly `bytes` again. Comparing the
/// lengths suffices (and costs no comparison of bytes): bincode decodes every other field
/// (floats, strings, booleans, tags) from exactly the bytes it would write, and an integer
/// read in a wider varint form than needed re-encodes shorter.
fn encodes_to<T: Serialize>(value: &T, bytes: &[u8]) -> bool {
    let mut count = Count(0);
    bincode::serde::encode_into_writer(value, &mut count, config()).is_ok()
        && count.0 == bytes.len()
}

/// A bincode writer that appends to a buffer in place (bincode's `std::io` adapter adds a
/// fallible call for every field written).
struct Append<'a>(&'a mut Vec<u8>);

impl bincode::enc::write::Writer for Append<'_> {
    #[inline(always)]
    fn write(&mut self, bytes: &[u8]) -> Result<(), bincode::error::EncodeError> {
        self.0.extend_from_slice(bytes);
        Ok(())
    }
}

/// The bytes of a value alone, as it follows a header (a body), or as a part of one.
pub fn encode_body<B: Serialize + ?Sized>(body: &B) -> Vec<u8> {
    let mut out = Vec::new();
    encode_body_into(body, &mut out);
    out
}

/// [`encode_body`], appended to `out`.
pub fn encode_body_into<B: Serialize + ?Sized>(body: &B, out: &mut Vec<u8>) {
    bincode::serde::encode_into_writer(body, Append(out), config())
        .expect("encoding a body cannot fail");
}

/// Encodes a header (a [`Header`] or a [`HeaderRef`]) and a body.
pub fn encode<'a, B: Serialize>(header: impl Into<HeaderRef<'a>>, body: &B) -> Vec<u8> {
    // One buffer, sized for a step sample: no reallocation on the loop's critical path.
    let mut out = Vec::with_capacity(512);
    bincode::serde::encode_into_writer(header.into(), Append(&mut out), config())
        .expect("encoding a header cannot fail");
    bincode::serde::encode_into_writer(body, Append(&mut out), config())
        .expect("encoding a body cannot fail");
    out
}

/// Decodes the header alone, checking the protocol version and the run id.
pub fn decode_header(bytes: &[u8], run: &str) -> Result<(Header, usize), WireError> {
    decode_header_ref(bytes, run).map(|(header, used)| (header.into(), used))
}

/// [`decode_header`], borrowing the names from `bytes`.
pub fn decode_header_ref<'a>(
    bytes: &'a [u8],
    run: &str,
) -> Result<(HeaderRef<'a>, usize), WireError> {
    let (header, used) = decode_header_of_any_run(bytes)?;
    if header.run != run {
        return Err(WireError::WrongRun {
            got: header.run.to_string(),
            sender: header.source.to_string(),
        });
    }
    Ok((header, used))
}

/// [`decode_header_ref`] without the check of the run id: for a reader that is on no run's keys
/// (a tool, a test), which then compares the run id itself.
pub fn decode_header_of_any_run(bytes: &[u8]) -> Result<(HeaderRef<'_>, usize), WireError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(WireError::TooLarge(bytes.len()));
    }
    let (header, used): (HeaderRef<'_>, usize) =
        bincode::serde::borrow_decode_from_slice(bytes, config())
            .map_err(|e| WireError::Malformed(format!("header: {}", describe(&e))))?;
    if !encodes_to(&header, &bytes[..used]) {
        return Err(WireError::NonCanonical("header"));
    }
    if header.protocol != PROTOCOL_VERSION {
        return Err(WireError::Version {
            got: header.protocol,
            sender: header.source.to_string(),
        });
    }
    Ok((header, used))
}

/// Decodes a whole message: header checks as [`decode_header`], then a body that must use every
/// remaining byte.
pub fn decode<B: DeserializeOwned + Serialize>(
    bytes: &[u8],
    run: &str,
) -> Result<(Header, B), WireError> {
    let (header, used) = decode_header_ref(bytes, run)?;
    let body = decode_body(&bytes[used..], header.source)?;
    Ok((header.into(), body))
}

/// Decodes a body from `source` that uses all of `bytes`, in the one encoding accepted.
pub fn decode_body<B: DeserializeOwned + Serialize>(
    bytes: &[u8],
    source: &str,
) -> Result<B, WireError> {
    decode_value(bytes).map_err(|e| match e {
        WireError::Malformed(why) => WireError::Malformed(format!("body from `{source}`: {why}")),
        e => e,
    })
}

/// Decodes a value that uses all of `bytes` (a body, or a part of one), in the one encoding
/// accepted.
pub fn decode_value<B: DeserializeOwned + Serialize>(bytes: &[u8]) -> Result<B, WireError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(WireError::TooLarge(bytes.len()));
    }
    let (body, used): (B, usize) = bincode::serde::decode_from_slice(bytes, config())
        .map_err(|e| WireError::Malformed(describe(&e)))?;
    if used != bytes.len() {
        return Err(WireError::Trailing(bytes.len() - used));
    }
    if !encodes_to(&body, bytes) {
        return Err(WireError::NonCanonical("body"));
    }
    Ok(body)
}

/// What bincode's error says, in words (its own text is the error's debug form).
fn describe(e: &bincode::error::DecodeError) -> String {
    use bincode::error::{DecodeError as E, IntegerType};
    let bits = |t: &IntegerType| match t {
        IntegerType::U8 | IntegerType::I8 => "8-bit",
        IntegerType::U16 | IntegerType::I16 => "16-bit",
        IntegerType::U32 | IntegerType::I32 => "32-bit",
        IntegerType::U64 | IntegerType::I64 | IntegerType::Usize | IntegerType::Isize => "64-bit",
        _ => "128-bit",
    };
    match e {
        E::UnexpectedEnd { additional } => format!(
            "truncated: {additional} more bytes needed where the message ends (it was cut, or a \
             length cannot fit in the bytes left)"
        ),
        E::LimitExceeded => {
            format!("a length that cannot fit in a message of at most {MAX_MESSAGE_BYTES} bytes")
        }
        // (bincode names the expected width wrongly for a u64 read from a slice, hence none
        // for the tags that no integer of the protocol may have.)
        E::InvalidIntegerType {
            found: IntegerType::U128,
            ..
        } => "varint tag 0xfe (a 128-bit integer) is not valid for any integer of the protocol"
            .to_string(),
        E::InvalidIntegerType {
            found: IntegerType::Reserved,
            ..
        } => "varint tag 0xff is not valid for any integer".to_string(),
        E::InvalidIntegerType { expected, found } => format!(
            "varint tag of a {} integer is not valid for a {} integer",
            bits(found),
            bits(expected)
        ),
        E::UnexpectedVariant {
            type_name: "Option<T>",
            found,
            ..
        } => format!("option tag {found} is not 0 or 1"),
        E::UnexpectedVariant {
            type_name, found, ..
        } => format!("{type_name}: unknown variant {found}"),
        E::InvalidBooleanValue(b) => format!("byte {b} is not a bool (0 or 1)"),
        E::Utf8 { inner } => format!("a string that is not valid UTF-8: {inner}"),
        E::OutsideUsizeRange(n) => format!("length {n} cannot fit in memory"),
        // serde's derived enums refuse an index beyond their variants with "invalid value:
        // integer `6`, expected variant index 0 <= i < 6".
        E::OtherString(text) => match text
            .strip_prefix("invalid value: integer `")
            .and_then(|rest| rest.split_once("`, expected variant index "))
        {
            Some((found, allowed)) => format!("unknown variant {found} (allowed: {allowed})"),
            None => text.clone(),
        },
        other => format!("{other:?}"),
    }
}

/// The participants' roles.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
pub enum Role {
    Plant,
    Controller,
    Trajectory,
    Recorder,
    /// A client that joins the lockstep (e.g. a Python federate).
    Federate,
}

impl Role {
    pub fn name(&self) -> &'static str {
        match self {
            Role::Plant => "plant",
            Role::Controller => "controller",
            Role::Trajectory => "trajectory",
            Role::Recorder => "recorder",
            Role::Federate => "federate",
        }
    }
}

/// The data topics, under `skidsim/<run>/data/`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
pub enum Topic {
    /// The plant's state sample at t_k: [`StateSample`].
    State,
    /// The trajectory's reference at step k: [`Reference`].
    Reference,
    /// The controller's output for step k: [`ControllerOutput`].
    Control,
    /// A federate's force ε for step k on the platform rows (N, N, N): `[f64; 3]`, published
    /// after it read the state of step k − 1 (for step 0, after the barrier).
    Force,
    /// The plant's records ([`PlantRecord`]: the state sample with what the plant applied), in
    /// batches, for recorders and observers: off the loop's critical path, which then sends each
    /// step's state to the controller alone.
    StateRecord,
    /// The controller's outputs again, in batches, for recorders and observers.
    ControlRecord,
}

/// Samples per batch on the batched topics (references and the record topics); far below the
/// grant window, so a batch never waits for a grant.
pub const BATCH: usize = 64;

impl Topic {
    pub const ALL: [Topic; 6] = [
        Topic::State,
        Topic::Reference,
        Topic::Control,
        Topic::Force,
        Topic::StateRecord,
        Topic::ControlRecord,
    ];

    pub fn name(&self) -> &'static str {
        match self {
            Topic::State => "state",
            Topic::Reference => "reference",
            Topic::Control => "control",
            Topic::Force => "force",
            Topic::StateRecord => "record/state",
            Topic::ControlRecord => "record/control",
        }
    }
}

/// A data message's body: a probe for the readiness barrier, the sample of its step, or the
/// samples of consecutive steps from its step on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Data<T> {
    /// Sent before step 0 until the first grant: whoever receives it knows the route exists.
    Hello,
    Sample(T),
    Batch(Vec<T>),
}

/// The plant's sample at t_k: the true state, what the sensor measured (the whole state: a
/// sensor fault may act on any measurement), and the environment the plant integrates step k in.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StateSample {
    pub truth: State,
    pub measured: State,
    pub env: Environment,
}

/// The plant's record of step k, published after it integrated the step: the state sample, the
/// input it applied (u1, u2, τ1, τ2, after the control link and the actuator faults) and the
/// [`skidsim_model::faults::flags`] of its sensor, control link and actuators.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlantRecord {
    pub sample: StateSample,
    pub applied: [f64; 4],
    pub faults: u32,
}

/// A decoded data sample of any topic.
#[derive(Clone, Debug, PartialEq)]
pub enum AnySample {
    State(StateSample),
    PlantRecord(PlantRecord),
    Reference(Reference),
    Control(Box<ControllerOutput>),
    Force([f64; 3]),
}

/// Decodes a data message of `topic`: `None` for a hello probe, else its samples, the first
/// of the header's step.
pub fn decode_data<'a>(
    topic: Topic,
    bytes: &'a [u8],
    run: &str,
) -> Result<(HeaderRef<'a>, Option<Vec<AnySample>>), WireError> {
    fn typed<'a, T: DeserializeOwned + Serialize>(
        bytes: &'a [u8],
        run: &str,
        wrap: fn(T) -> AnySample,
    ) -> Result<(HeaderRef<'a>, Option<Vec<AnySample>>), WireError> {
        let (h, used) = decode_header_ref(bytes, run)?;
        let samples = match decode_body::<Data<T>>(&bytes[used..], h.source)? {
            Data::Hello => None,
            Data::Sample(s) => Some(vec![wrap(s)]),
            Data::Batch(v) => Some(v.into_iter().map(wrap).collect()),
        };
        Ok((h, samples))
    }
    let control = |c| AnySample::Control(Box::new(c));
    match topic {
        Topic::State => typed(bytes, run, AnySample::State),
        Topic::StateRecord => typed(bytes, run, AnySample::PlantRecord),
        Topic::Reference => typed(bytes, run, AnySample::Reference),
        Topic::Control | Topic::ControlRecord => typed(bytes, run, control),
        Topic::Force => typed(bytes, run, AnySample::Force),
    }
}

/// A participant asks to join (query on `ctl/join`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JoinRequest {
    pub role: Role,
    /// A blocking participant holds the grants at the steps it requests (a federate).
    pub blocking: bool,
    /// Chosen at random by the process: tells a replacement from the instance it replaces
    /// (the name is the same), also in its liveliness token's key.
    pub instance: u64,
}

/// The time-master's answer to a join.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum JoinReply {
    Accepted(Box<Admission>),
    Refused(String),
}

/// What a participant gets when it joins: the run, and the keys it seals with and opens the
/// time-master's messages with ([`crate::seal`]). A reply reaches only the one who asked.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Admission {
    pub config: RunConfig,
    /// This instance's own key: everything it sends is sealed with it.
    pub key: KeyBytes,
    /// The key of the time-master's messages.
    pub master_key: KeyBytes,
}

/// The time-master's answer to a readiness report (`ctl/ready`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum ReadyReply {
    /// Ready in this epoch: the instances in the run and their keys, the only senders whose
    /// samples count until the next restore.
    Ready(Vec<SenderKey>),
    /// Not yet (a participant has not joined, or the report is of an epoch the run has left):
    /// report again.
    NotYet(String),
    Refused(String),
}

/// A participant's instance in the run and its key.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SenderKey {
    pub name: String,
    pub instance: u64,
    pub key: KeyBytes,
}

/// What every participant needs to know of the run: the scenario (one file configures a run)
/// and the lockstep parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    /// The scenario file's text; each participant takes its part.
    pub scenario_toml: String,
    /// The run's events (the scenario's, or a replayed log).
    pub events: Vec<ScheduledEvent>,
    pub steps: u64,
    /// How far beyond the slowest participant grants may reach, in steps.
    pub window: u64,
    /// The federate whose force samples the plant applies as ε at every step, if any.
    pub force_from: Option<String>,
    /// Every participant sends a snapshot at the steps that are multiples of this (0: no
    /// checkpoints, a lost participant fails the run).
    pub checkpoint_every: u64,
}

impl RunConfig {
    /// Whether step k is a checkpoint: everyone snapshots there before computing it.
    pub fn is_checkpoint(&self, k: u64) -> bool {
        self.checkpoint_every > 0 && k % self.checkpoint_every == 0 && k < self.steps
    }
}

/// A participant's snapshot at a checkpoint step (on `ctl/checkpoint/<name>`; the header's step
/// is the checkpoint's). Taken before the step is computed, after every output below it was
/// published and every input below it consumed, so no message is in flight across the cut and
/// the snapshot needs no pending inputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// The participant's state, encoded by its service.
    pub state: Vec<u8>,
}

/// The time-master's instruction to go back to a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RestorePoint {
    /// The epoch the run continues in.
    pub epoch: u64,
    /// The checkpoint's step: every participant continues from it.
    pub step: u64,
    /// The whole event log: the events from `step` on apply again.
    pub events: Vec<ScheduledEvent>,
    /// Every participant's snapshot at `step`, by name.
    pub snapshots: Vec<(String, Vec<u8>)>,
    /// The instance of each participant that continues the run; any other instance of the same
    /// name has been replaced and must stop.
    pub instances: Vec<(String, u64)>,
}

impl RestorePoint {
    pub fn snapshot_of(&self, name: &str) -> Option<&[u8]> {
        self.snapshots
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, s)| s.as_slice())
    }

    pub fn instance_of(&self, name: &str) -> Option<u64> {
        self.instances
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, i)| *i)
    }
}

/// Messages of the time-master on `ctl/grant`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum MasterMessage {
    /// The master is waiting at the readiness barrier (sent periodically until step 0).
    Barrier,
    /// Every participant may compute the steps below `horizon`. `events` are the events injected
    /// since the previous grant, numbered from `first_event` in the run's log.
    Grant {
        horizon: u64,
        first_event: u64,
        events: Vec<ScheduledEvent>,
    },
    /// The run is over; every participant stops. Carries every participant's final report.
    Finished(Vec<Report>),
    /// The run failed; every participant stops.
    Abort(String),
    /// Participants were lost (named, with why): no grants until their replacements joined.
    /// Sent periodically while waiting, so supervisors can restart them.
    Recovering(Vec<Lost>),
    /// Go back to a checkpoint (sent periodically until every participant is ready again).
    Restore(Box<RestorePoint>),
}

/// A participant the run lost, and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Lost {
    pub name: String,
    /// Its instance that was lost.
    pub instance: u64,
    /// What happened ("vanished at step 1234", "hung: no heartbeat for 1500 ms").
    pub why: String,
}

/// A participant's progress (on `ctl/progress`, periodically: it is also the heartbeat).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// The next step it will compute (all below are done).
    pub next_step: u64,
    /// For a blocking participant: the step it asks to be granted up to (exclusive).
    pub request: Option<u64>,
    pub finished: bool,
    /// Messages it rejected so far.
    pub rejected: u64,
    /// At the end, the digest of what it recorded (the recorder).
    pub digest: Option<String>,
    /// Two different samples of one step reached it, both sealed with their producer's key: the
    /// run cannot be trusted and fails (sent once, before the participant stops).
    pub conflict: Option<String>,
}

/// A participant's final report, as the time-master saw it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub name: String,
    pub role: Role,
    pub progress: Progress,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_borrowed_header_encodes_and_decodes_as_the_owned_one() {
        let header = Header {
            protocol: PROTOCOL_VERSION,
            run: "run-1".into(),
            source: "plant".into(),
            step: 300,
            epoch: 2,
        };
        let owned = encode(&header, &Data::Sample(1.5f64));
        let borrowed = encode(HeaderRef::from(&header), &Data::Sample(1.5f64));
        assert_eq!(owned, borrowed);
        let (decoded, used) = decode_header_ref(&owned, "run-1").unwrap();
        assert_eq!(Header::from(decoded), header);
        assert_eq!(decode_header(&owned, "run-1").unwrap(), (header, used));
    }
}
