//! Fuzzing the `inject` queryable's decoder ([`TimeMaster::handle_inject`]) with proptest: arbitrary bytes,
//! JSON-ish token soup, and well-formed requests whose numbers are NaN, infinite, huge,
//! negative or in range, placed in the past, the future, after the end or nowhere. Properties:
//! no panic; a refusal of a known kind with a message; an acceptance exactly when an independent
//! oracle says the request is valid, and then one event, in range, in the log; nothing in the log
//! after a refusal; the reply always serialises.
//!
//! Deterministic: a fixed seed, a fixed number of cases, no failure files.

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, RngSeed};
use skidsim_lockstep::master::{MasterConfig, Phase, TimeMaster};
use skidsim_protocol::events::Event;
use skidsim_protocol::wire::{
    JoinReply, MasterMessage, ReadyReply, Role, RunConfig, PROTOCOL_VERSION,
};

const STEPS: u64 = 100_000;
const WINDOW: u64 = 4096;
const DT: f64 = 0.001;
const KINDS: [&str; 6] = [
    "malformed",
    "unknown_target",
    "invalid",
    "past",
    "after_end",
    "not_running",
];

fn config(cases: u32) -> Config {
    Config {
        cases,
        failure_persistence: None,
        rng_algorithm: RngAlgorithm::ChaCha,
        rng_seed: RngSeed::Fixed(0x1a7e_c7ed_0000_0007),
        fork: false,
        timeout: 0,
        ..Config::default()
    }
}

/// A running master whose grants reach step WINDOW (so earlier steps are in the past).
fn running_master() -> TimeMaster {
    let mut m = TimeMaster::new(MasterConfig {
        run: RunConfig {
            scenario_toml: String::new(),
            events: vec![],
            steps: STEPS,
            window: WINDOW,
            force_from: None,
            checkpoint_every: 0,
        },
        expected: vec![("plant".into(), Role::Plant)],
        heartbeat_timeout_ms: 1000,
        stall_timeout_ms: 0,
        recovery_timeout_ms: 0,
        steps_per_ms: None,
    });
    assert!(matches!(
        m.join("plant", PROTOCOL_VERSION, Role::Plant, false, 1, 0),
        JoinReply::Accepted(_)
    ));
    assert!(matches!(m.ready("plant", 0, 0), ReadyReply::Ready(_)));
    assert_eq!(*m.phase(), Phase::Running);
    assert!(matches!(m.poll(), Some(MasterMessage::Grant { .. })));
    assert_eq!(m.granted(), WINDOW);
    m
}

/// Submits `payload` and checks what holds for every reply; returns whether it was accepted.
fn submit(payload: &[u8]) -> Result<bool, TestCaseError> {
    let mut m = running_master();
    let before = m.event_log().len();
    let (reply, placed) = m.handle_inject(DT, payload);
    prop_assert!(serde_json::to_vec(&reply).is_ok());
    if reply.accepted {
        let placed = placed.expect("an accepted injection is placed");
        prop_assert_eq!(reply.step, Some(placed.step));
        prop_assert!(placed.step >= WINDOW && placed.step < STEPS);
        prop_assert!(placed.event.validate().is_ok());
        prop_assert_eq!(m.event_log().len(), before + 1);
        prop_assert_eq!(m.event_log()[before], placed);
        Ok(true)
    } else {
        prop_assert!(placed.is_none());
        prop_assert_eq!(m.event_log().len(), before, "a refusal changed the log");
        let kind = reply.kind.as_deref().unwrap_or("");
        prop_assert!(KINDS.contains(&kind), "unknown kind {:?}", kind);
        let error = reply.error.as_deref().unwrap_or("");
        prop_assert!(error.len() > 10, "unclear error {:?}", error);
        Ok(false)
    }
}

/// A number as JSON text, and its value when it is one JSON can carry as a finite f64.
fn number() -> impl Strategy<Value = (String, Option<f64>)> {
    let special = prop_oneof![
        Just(("NaN".to_string(), None)),
        Just(("Infinity".to_string(), None)),
        Just(("-Infinity".to_string(), None)),
        Just(("1e309".to_string(), None)),
        Just(("-1e400".to_string(), None)),
        Just(("\"1.0\"".to_string(), None)),
        Just(("null".to_string(), None)),
        Just(("true".to_string(), None)),
        Just(("[]".to_string(), None)),
    ];
    let finite = prop_oneof![
        -1.0e6..1.0e6f64,
        -10.0..10.0f64,
        0.0..5.0f64,
        Just(0.0),
        Just(-0.0),
        Just(5.0),
        Just(10.0),
        Just(1.0e5),
        Just(-1.0e5),
        Just(1.0e300),
        Just(-1.0e300),
        Just(f64::MAX),
        Just(f64::MIN_POSITIVE),
        Just(-1e-300),
    ]
    .prop_map(|v| (format!("{v:?}"), Some(v)));
    prop_oneof![1 => special, 4 => finite]
}

/// An event as JSON and whether its values are valid.
fn event() -> impl Strategy<Value = (String, bool)> {
    let within = |v: Option<f64>, lo: f64, hi: f64| v.is_some_and(|v| (lo..=hi).contains(&v));
    prop_oneof![
        (number(), number()).prop_map(move |((a1, v1), (a2, v2))| (
            format!(r#"{{"terrain": {{"a1": {a1}, "a2": {a2}}}}}"#),
            within(v1, 0.0, 5.0) && within(v2, 0.0, 5.0)
        )),
        (number(), number(), number()).prop_map(move |((f0, v0), (f1, v1), (f2, v2))| (
            format!(r#"{{"disturbance": {{"force": [{f0}, {f1}, {f2}]}}}}"#),
            [v0, v1, v2].iter().all(|v| within(*v, -1e5, 1e5))
        )),
        (
            prop::sample::select(vec!["eta1", "eta2", "eta3r", "eta4", "x"]),
            number(),
            prop_oneof![
                any::<u64>().prop_map(|s| (s.to_string(), true)),
                Just(("-1".to_string(), false)),
                Just(("18446744073709551616".to_string(), false)),
                Just(("1.5".to_string(), false)),
            ],
        )
            .prop_map(move |(channel, (sigma, vs), (seed, seed_ok))| (
                format!(
                    r#"{{"noise": {{"channel": "{channel}", "sigma": {sigma}, "seed": {seed}}}}}"#
                ),
                channel.starts_with("eta") && channel != "eta4" && within(vs, 0.0, 10.0) && seed_ok
            )),
        Just((r#"{"earthquake": {"magnitude": 9.0}}"#.to_string(), false)),
        Just((r#"{"terrain": {"a1": 0.5}}"#.to_string(), false)),
        Just((
            r#"{"terrain": {"a1": 0.5, "a2": 0.5, "a3": 1}}"#.to_string(),
            false
        )),
    ]
}

/// When the event applies (a JSON fragment to append) and the step it means, if any.
fn placement() -> impl Strategy<Value = (String, Result<Option<u64>, ()>)> {
    prop_oneof![
        Just((String::new(), Ok(None))),
        (0..2 * STEPS).prop_map(|s| (format!(r#", "at_step": {s}"#), Ok(Some(s)))),
        any::<u64>().prop_map(|s| (format!(r#", "at_step": {s}"#), Ok(Some(s)))),
        Just((r#", "at_step": -1"#.to_string(), Err(()))),
        Just((r#", "at_step": 1e3"#.to_string(), Err(()))),
        number().prop_map(|(t, v)| {
            let step = match v {
                Some(t) if t >= 0.0 => Ok(Some((t / DT).round() as u64)),
                _ => Err(()),
            };
            (format!(r#", "at_time": {t}"#), step)
        }),
        Just((r#", "at_time": 5.0, "at_step": 5000"#.to_string(), Err(()))),
        Just((r#", "when": 3"#.to_string(), Err(()))),
    ]
}

/// Fragments of inject requests, for token soup.
fn token() -> impl Strategy<Value = String> {
    prop_oneof![
        prop::sample::select(vec![
            "{",
            "}",
            "[",
            "]",
            ":",
            ",",
            "\"event\"",
            "\"terrain\"",
            "\"disturbance\"",
            "\"noise\"",
            "\"a1\"",
            "\"a2\"",
            "\"force\"",
            "\"channel\"",
            "\"sigma\"",
            "\"seed\"",
            "\"eta1\"",
            "\"at_time\"",
            "\"at_step\"",
            "NaN",
            "Infinity",
            "1e999",
            "-0",
            "null",
            "true",
            "\"",
            "\\",
            "\u{0}",
            "\u{fffd}",
            " ",
        ])
        .prop_map(str::to_string),
        number().prop_map(|(t, _)| t),
        any::<u64>().prop_map(|n| n.to_string()),
    ]
}

proptest! {
    #![proptest_config(config(2000))]

    #[test]
    fn arbitrary_bytes_are_refused_clearly(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        prop_assert!(!submit(&bytes)?, "arbitrary bytes were accepted");
    }

    #[test]
    fn json_token_soup_never_panics(tokens in prop::collection::vec(token(), 0..40)) {
        let text = tokens.concat();
        // Soup is almost never a valid request; whatever is accepted passed every check above.
        submit(text.as_bytes())?;
    }

    /// Well-formed requests: accepted exactly when every value is in range and the step is
    /// granted-or-later and before the end.
    #[test]
    fn structured_requests_are_accepted_exactly_when_valid(
        (event, values_ok) in event(),
        (at, step) in placement(),
    ) {
        let text = format!(r#"{{"event": {event}{at}}}"#);
        let placed_ok = match step {
            Err(()) => false,
            Ok(None) => true,
            Ok(Some(s)) => (WINDOW..STEPS).contains(&s),
        };
        let accepted = submit(text.as_bytes())?;
        prop_assert_eq!(accepted, values_ok && placed_ok, "{}", text);
    }
}

#[test]
fn out_of_range_values_are_refused_naming_field_value_and_range() {
    for (text, names) in [
        (
            r#"{"event": {"terrain": {"a1": 7.5, "a2": 0.1}}}"#,
            &["a1", "7.5", "[0, 5]"][..],
        ),
        (
            r#"{"event": {"disturbance": {"force": [0, -2e5, 0]}}}"#,
            &["force[1]", "-200000", "[-100000, 100000]"],
        ),
        (
            r#"{"event": {"noise": {"channel": "eta2", "sigma": -0.5, "seed": 1}}}"#,
            &["sigma", "-0.5", "[0, 10]"],
        ),
        (
            r#"{"event": {"terrain": {"a1": 0.5, "a2": 0.5}}, "at_time": -3.0}"#,
            &["at_time", "-3", ">= 0"],
        ),
    ] {
        let mut m = running_master();
        let (reply, placed) = m.handle_inject(DT, text.as_bytes());
        assert!(!reply.accepted && placed.is_none(), "{text}");
        assert_eq!(reply.kind.as_deref(), Some("invalid"), "{text}");
        let error = reply.error.unwrap();
        for name in names {
            assert!(error.contains(name), "{text}: {error} does not name {name}");
        }
    }
    // NaN and infinities cannot be written in JSON; the parser refuses them as malformed.
    for text in [
        r#"{"event": {"terrain": {"a1": NaN, "a2": 0.1}}}"#,
        r#"{"event": {"disturbance": {"force": [Infinity, 0, 0]}}}"#,
    ] {
        let (reply, _) = running_master().handle_inject(DT, text.as_bytes());
        assert_eq!(reply.kind.as_deref(), Some("malformed"), "{text}");
    }
    // A number beyond its type's range is a value refused, whichever field it is in.
    for text in [
        r#"{"event": {"terrain": {"a1": 1e999, "a2": 0.1}}}"#,
        r#"{"event": {"terrain": {"a1": 0.5, "a2": 0.1}}, "at_step": -1}"#,
        r#"{"event": {"terrain": {"a1": 0.5, "a2": 0.1}}, "at_step": 18446744073709551616}"#,
        r#"{"event": {"terrain": {"a1": 0.5, "a2": 0.1}}, "at_step": 1e30}"#,
    ] {
        let (reply, _) = running_master().handle_inject(DT, text.as_bytes());
        assert_eq!(reply.kind.as_deref(), Some("invalid"), "{text}: {reply:?}");
    }
    // Through the model's check, which the master applies, NaN and infinities are invalid.
    for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        assert!(Event::Disturbance([0.0, v, 0.0]).validate().is_err());
    }
}
