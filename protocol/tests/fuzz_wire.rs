//! Fuzzing the wire decoders (every decoder of network input but the JSON inject request, which
//! `fuzz_inject.rs` covers) with proptest: arbitrary bytes, a valid header followed by arbitrary
//! bytes, and the golden messages with bits flipped, bytes overwritten, inserted, truncated and
//! appended. Properties: no panic; an error that says what is wrong, or a value that re-encodes
//! to exactly the bytes given; allocation bounded by the message limit whatever lengths a message
//! declares (measured by a counting allocator).
//!
//! Deterministic: a fixed seed, a fixed number of cases, no failure files. (cargo-fuzz needs a
//! nightly toolchain; these properties run in every `cargo test`.)

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, RngSeed};
use serde::Serialize;
use skidsim_model::controller::ControllerOutput;
use skidsim_model::trajectory::Reference;
use skidsim_protocol::saved::SavedRun;
use skidsim_protocol::wire::{
    decode, decode_data, decode_header, encode, Data, Header, JoinReply, JoinRequest,
    MasterMessage, PlantRecord, Progress, ReadyReply, Role, Snapshot, StateSample, Topic,
    WireError, MAX_MESSAGE_BYTES, PROTOCOL_VERSION,
};

// ---- a counting allocator: the largest single allocation and the bytes allocated, per thread

struct Counting;

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
    static TOTAL: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
    let _ = TOTAL.try_with(|t| t.set(t.get().saturating_add(size)));
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Runs `f` and returns its result with the largest single allocation and the total allocated
/// on this thread meanwhile.
fn measured<R>(f: impl FnOnce() -> R) -> (R, usize, usize) {
    LARGEST.with(|l| l.set(0));
    TOTAL.with(|t| t.set(0));
    let r = f();
    (r, LARGEST.with(Cell::get), TOTAL.with(Cell::get))
}

// ---- the decoders

const RUN: &str = "golden-run";

fn config(cases: u32) -> Config {
    Config {
        cases,
        failure_persistence: None,
        rng_algorithm: RngAlgorithm::ChaCha,
        rng_seed: RngSeed::Fixed(0x5ec0_de5e_ed00_0007),
        fork: false,
        timeout: 0,
        max_shrink_iters: 2000,
        ..Config::default()
    }
}

fn header(step: u64) -> Header {
    Header {
        protocol: PROTOCOL_VERSION,
        run: RUN.into(),
        source: "plant".into(),
        step,
        epoch: 0,
    }
}

/// An error must say something; a value must re-encode to the bytes it came from.
fn check_result<B: Serialize>(
    what: &str,
    bytes: &[u8],
    r: Result<(Header, B), WireError>,
) -> Result<bool, TestCaseError> {
    match r {
        Ok((h, body)) => {
            prop_assert_eq!(
                &encode(&h, &body)[..],
                bytes,
                "{} decoded but does not re-encode to its bytes",
                what
            );
            Ok(true)
        }
        Err(e) => {
            prop_assert!(e.to_string().len() > 10, "{}: unclear error {:?}", what, e);
            Ok(false)
        }
    }
}

/// Every decoder of network input on `bytes`; how many accepted them. Also checks that no
/// decoder allocated more than the message limit allows.
fn all_decoders(bytes: &[u8]) -> Result<usize, TestCaseError> {
    let (accepted, largest, _) = measured(|| -> Result<usize, TestCaseError> {
        let mut n = 0;
        match decode_header(bytes, RUN) {
            Ok((h, used)) => {
                prop_assert!(used <= bytes.len());
                prop_assert_eq!(&encode(&h, &())[..], &bytes[..used]);
                n += 1;
            }
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
        for topic in Topic::ALL {
            match decode_data(topic, bytes, RUN) {
                Ok((h, samples)) => {
                    // The samples re-encode to the message, as a hello, a sample or a batch.
                    let again = match (topic, samples.as_deref()) {
                        (_, None) => encode(h, &Data::<()>::Hello),
                        (Topic::State, Some(_)) => reencode::<StateSample>(bytes),
                        (Topic::StateRecord, Some(_)) => reencode::<PlantRecord>(bytes),
                        (Topic::Reference, Some(_)) => reencode::<Reference>(bytes),
                        (Topic::Control | Topic::ControlRecord, Some(_)) => {
                            reencode::<ControllerOutput>(bytes)
                        }
                        (Topic::Force, Some(_)) => reencode::<[f64; 3]>(bytes),
                    };
                    prop_assert_eq!(&again[..], bytes, "{:?} does not re-encode", topic);
                    n += 1;
                }
                Err(e) => prop_assert!(e.to_string().len() > 10, "{:?}", e),
            }
        }
        let m = decode::<MasterMessage>(bytes, RUN);
        n += check_result("master message", bytes, m)? as usize;
        let j = decode::<JoinRequest>(bytes, RUN);
        n += check_result("join request", bytes, j)? as usize;
        let j = decode::<JoinReply>(bytes, RUN);
        n += check_result("join reply", bytes, j)? as usize;
        let p = decode::<Progress>(bytes, RUN);
        n += check_result("progress", bytes, p)? as usize;
        let r = decode::<()>(bytes, RUN);
        n += check_result("ready report", bytes, r)? as usize;
        let a = decode::<ReadyReply>(bytes, RUN);
        n += check_result("ready answer", bytes, a)? as usize;
        let c = decode::<Snapshot>(bytes, RUN);
        n += check_result("snapshot", bytes, c)? as usize;
        let saved = decode::<SavedRun>(bytes, RUN);
        n += check_result("checkpoint file", bytes, saved)? as usize;
        Ok(n)
    });
    prop_assert!(
        largest <= MAX_MESSAGE_BYTES + 64 * 1024,
        "a decoder allocated {} bytes at once for a message of {} bytes",
        largest,
        bytes.len()
    );
    accepted
}

fn reencode<T: serde::de::DeserializeOwned + Serialize>(bytes: &[u8]) -> Vec<u8> {
    let (h, d): (Header, Data<T>) = decode(bytes, RUN).expect("decoded once already");
    encode(&h, &d)
}

fn golden() -> Vec<(String, Vec<u8>)> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/messages.json");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    v.as_array()
        .unwrap()
        .iter()
        .map(|m| {
            (
                m["name"].as_str().unwrap().to_string(),
                hex::decode(m["hex"].as_str().unwrap()).unwrap(),
            )
        })
        .collect()
}

/// Bytes that are often meaningful to bincode: small enum indices and lengths, the varint
/// markers, and anything.
fn wire_byte() -> impl Strategy<Value = u8> {
    prop_oneof![
        3 => any::<u8>(),
        3 => 0u8..4,
        1 => 250u8..=255,
    ]
}

#[derive(Clone, Debug)]
enum Mutation {
    Flip(usize, u8),
    Set(usize, u8),
    Insert(usize, u8),
    Remove(usize),
    Truncate(usize),
    Extend(Vec<u8>),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(i, b)| Mutation::Flip(i, b)),
        (any::<usize>(), wire_byte()).prop_map(|(i, b)| Mutation::Set(i, b)),
        (any::<usize>(), wire_byte()).prop_map(|(i, b)| Mutation::Insert(i, b)),
        any::<usize>().prop_map(Mutation::Remove),
        any::<usize>().prop_map(Mutation::Truncate),
        prop::collection::vec(wire_byte(), 1..16).prop_map(Mutation::Extend),
    ]
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let n = bytes.len().max(1);
    match m {
        Mutation::Flip(i, bit) if !bytes.is_empty() => bytes[i % n] ^= 1 << bit,
        Mutation::Set(i, b) if !bytes.is_empty() => bytes[i % n] = *b,
        Mutation::Insert(i, b) => bytes.insert(i % (bytes.len() + 1), *b),
        Mutation::Remove(i) if !bytes.is_empty() => {
            bytes.remove(i % n);
        }
        Mutation::Truncate(i) => bytes.truncate(i % n),
        Mutation::Extend(more) => bytes.extend(more),
        _ => {}
    }
}

proptest! {
    #![proptest_config(config(2000))]

    /// Arbitrary bytes: every decoder answers with an error or a value that re-encodes exactly.
    #[test]
    fn arbitrary_bytes_never_panic_and_fail_clearly(
        bytes in prop::collection::vec(any::<u8>(), 0..600)
    ) {
        all_decoders(&bytes)?;
    }

    /// A valid header, then arbitrary bytes: reaches every body decoder.
    #[test]
    fn a_valid_header_then_arbitrary_bytes_never_panic(
        step in any::<u64>(),
        source in "[a-z]{0,12}",
        body in prop::collection::vec(wire_byte(), 0..600),
    ) {
        let mut bytes = encode(&Header { source, ..header(step) }, &());
        bytes.extend(body);
        all_decoders(&bytes)?;
    }

    /// The golden messages, mutated one to four times: no panic, clear errors, exact values.
    #[test]
    fn mutated_golden_messages_never_panic(
        which in any::<prop::sample::Index>(),
        mutations in prop::collection::vec(mutation(), 1..5),
    ) {
        let messages = golden();
        let mut bytes = messages[which.index(messages.len())].1.clone();
        for m in &mutations {
            apply(&mut bytes, m);
        }
        all_decoders(&bytes)?;
    }
}

#[test]
fn every_golden_message_decodes_with_its_type_and_re_encodes_exactly() {
    for (name, bytes) in golden() {
        let accepted = all_decoders(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(accepted >= 2, "{name}: accepted by {accepted} decoders");
        let ok = match name.as_str() {
            "state sample" | "hello" => decode_data(Topic::State, &bytes, RUN).is_ok(),
            "reference sample" | "reference batch" => {
                decode_data(Topic::Reference, &bytes, RUN).is_ok()
            }
            "control sample" => decode_data(Topic::Control, &bytes, RUN).is_ok(),
            "plant record" => decode_data(Topic::StateRecord, &bytes, RUN).is_ok(),
            "force sample" => decode_data(Topic::Force, &bytes, RUN).is_ok(),
            "join request" | "join request of a plant" => {
                decode::<JoinRequest>(&bytes, RUN).is_ok()
            }
            "join accepted" | "join refused" => decode::<JoinReply>(&bytes, RUN).is_ok(),
            "barrier"
            | "grant"
            | "grant with faults"
            | "grant with every fault target"
            | "finished"
            | "finished with every role"
            | "abort"
            | "recovering"
            | "restore in epoch 3" => decode::<MasterMessage>(&bytes, RUN).is_ok(),
            "snapshot in epoch 3" => decode::<Snapshot>(&bytes, RUN).is_ok(),
            "progress" | "final progress" => decode::<Progress>(&bytes, RUN).is_ok(),
            "ready request" => decode::<()>(&bytes, RUN).is_ok(),
            "ready accepted" | "ready not yet" | "ready refused" => {
                decode::<ReadyReply>(&bytes, RUN).is_ok()
            }
            other => panic!("golden message {other} has no decoder here"),
        };
        assert!(ok, "{name} does not decode as its type");
    }
}

/// The varint form of `n` that bincode reads for any integer up to 64 bits: 0xfd then 8 bytes.
fn wide_u64(n: u64) -> Vec<u8> {
    let mut v = vec![0xfd];
    v.extend(n.to_le_bytes());
    v
}

/// A message declaring 2^60 elements (or bytes) is refused at once, allocating at most the
/// message limit and nothing near what it declares.
#[test]
fn huge_declared_lengths_are_refused_quickly_with_bounded_allocation() {
    let huge = wide_u64(1 << 60);
    let head = encode(&header(64), &());
    let mut cases: Vec<(&str, Vec<u8>)> = Vec::new();
    // A batch (variant 2) of 2^60 samples, on every topic.
    let mut batch = head.clone();
    batch.push(2);
    batch.extend(&huge);
    batch.extend([0u8; 64]);
    cases.push(("batch of 2^60 samples", batch));
    // A grant (variant 1) with 2^60 events; a finished message (variant 2) with 2^60 reports.
    let mut grant = head.clone();
    grant.extend([1, 10, 0]);
    grant.extend(&huge);
    grant.extend([0u8; 32]);
    cases.push(("grant of 2^60 events", grant));
    let mut finished = head.clone();
    finished.push(2);
    finished.extend(&huge);
    cases.push(("finished with 2^60 reports", finished));
    // An accepted join whose scenario text declares 2^60 bytes, and one declaring just under
    // the limit (which the limit allows, but the input does not hold).
    for (what, n) in [
        ("scenario of 2^60 bytes", 1u64 << 60),
        (
            "scenario of 1 MiB - 1 bytes",
            (MAX_MESSAGE_BYTES - 1) as u64,
        ),
    ] {
        let mut join = head.clone();
        join.push(0);
        join.extend(wide_u64(n));
        join.extend(b"name = 1");
        cases.push((what, join));
    }
    // A header whose run id declares 2^60 bytes.
    let mut run = vec![PROTOCOL_VERSION as u8];
    run.extend(&huge);
    run.extend(b"golden-run");
    cases.push(("run id of 2^60 bytes", run));

    for (what, bytes) in &cases {
        let started = Instant::now();
        let (results, largest, total) = measured(|| {
            let mut errors: Vec<String> = Topic::ALL
                .iter()
                .map(|t| decode_data(*t, bytes, RUN).map(drop))
                .chain([
                    decode::<MasterMessage>(bytes, RUN).map(drop),
                    decode::<JoinReply>(bytes, RUN).map(drop),
                    decode::<Progress>(bytes, RUN).map(drop),
                    decode::<Snapshot>(bytes, RUN).map(drop),
                    decode::<SavedRun>(bytes, RUN).map(drop),
                ])
                .map(|r| {
                    r.expect_err("a truncated message cannot decode")
                        .to_string()
                })
                .collect();
            errors.dedup();
            errors
        });
        let took = started.elapsed();
        assert!(took < Duration::from_secs(1), "{what}: {took:?} to refuse");
        assert!(
            largest <= MAX_MESSAGE_BYTES,
            "{what}: {largest} bytes allocated at once"
        );
        assert!(
            total <= 16 * MAX_MESSAGE_BYTES,
            "{what}: {total} bytes allocated in all"
        );
        for e in &results {
            // Refused for its contents (read by a decoder of another type, it may instead
            // leave bytes over), never for its header.
            assert!(
                e.starts_with("malformed message:")
                    || e.ends_with("trailing bytes after the message"),
                "{what}: unexpected error {e}"
            );
        }
        println!("{what}: refused in {took:?}, largest allocation {largest} B, total {total} B: {results:?}");
    }
}

#[test]
fn a_message_over_the_limit_is_refused_before_decoding() {
    let mut bytes = golden()[0].1.clone();
    bytes.resize(MAX_MESSAGE_BYTES + 1, 0);
    let (r, largest, _) = measured(|| decode_data(Topic::State, &bytes, RUN));
    assert_eq!(r.unwrap_err(), WireError::TooLarge(MAX_MESSAGE_BYTES + 1));
    assert!(largest < 1024, "allocated {largest} bytes");
}

#[test]
fn integers_in_wider_varint_forms_are_refused_as_non_canonical() {
    let (_, state) = golden().into_iter().next().unwrap();
    assert!(decode_data(Topic::State, &state, RUN).is_ok());
    // The header's step 7 as 0xfb 0x07 0x00 instead of 0x07.
    let head = encode(&header(7), &());
    let mut wide = head[..head.len() - 1].to_vec();
    wide.extend([0xfb, 7, 0]);
    wide.extend(&state[head.len()..]);
    assert_eq!(
        decode_data(Topic::State, &wide, RUN).unwrap_err(),
        WireError::NonCanonical("header")
    );
    // A join request's role (federate, 4) as 0xfb 0x04 0x00.
    let join = encode(
        &header(0),
        &JoinRequest {
            role: Role::Federate,
            blocking: true,
            instance: 0,
        },
    );
    let body = join.len() - 3;
    assert_eq!(&join[body..], &[4, 1, 0]);
    let mut wide = join[..body].to_vec();
    wide.extend([0xfb, 4, 0, 1, 0]);
    assert_eq!(
        decode::<JoinRequest>(&wide, RUN).unwrap_err(),
        WireError::NonCanonical("body")
    );
}
