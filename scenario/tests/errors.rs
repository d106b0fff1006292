//! Bad scenario files: each kind of error is rejected with a message that names the
//! key and, for a value out of range, the allowed range. Each case is an edit of
//! `scenarios/paper.toml`.

const PAPER: &str = include_str!("../../scenarios/paper.toml");

/// The paper scenario with `from` (which must stand in it exactly once) replaced by `to`.
fn edited(from: &str, to: &str) -> String {
    assert_eq!(PAPER.matches(from).count(), 1, "{from:?} is not unique");
    PAPER.replacen(from, to, 1)
}

/// The paper scenario with `extra` appended.
fn with(extra: &str) -> String {
    format!("{PAPER}\n{extra}")
}

/// One bad file: the key the error must carry (empty for an error of the TOML parser, whose
/// message names the key instead) and what its message must say.
struct Case {
    what: &'static str,
    text: String,
    key: &'static str,
    says: &'static [&'static str],
}

fn case(
    what: &'static str,
    text: String,
    key: &'static str,
    says: &'static [&'static str],
) -> Case {
    Case {
        what,
        text,
        key,
        says,
    }
}

fn cases() -> Vec<Case> {
    const SEGMENT_0_FROM: &str = "from = 0.0\nkind = \"line\"";
    const TERRAIN_0: &str = "from = 0.0\na = [0.9, 0.1]";
    vec![
        // Keys the parser rejects.
        case(
            "unknown key",
            edited("substeps = 4", "substeps = 4\nspeed = 3"),
            "",
            &["unknown field `speed`", "expected one of"],
        ),
        case(
            "a component that is not FILE.py:CLASS",
            with("[components]\ncontroller = \"pd.py\"\n"),
            "components.controller",
            &["`pd.py` is not FILE.py:CLASS nor FILE.fmu"],
        ),
        case(
            "a plant component that is not FILE.py:CLASS",
            with("[components]\nplant = \"plant.py:1\"\n"),
            "components.plant",
            &["`plant.py:1` is not FILE.py:CLASS nor FILE.fmu"],
        ),
        case(
            "an FMU parameter that is an array",
            with("[components.fmu.controller.parameters]\nki_x = [1.0]\n"),
            "components.fmu.controller.parameters.ki_x",
            &["takes a number, a boolean or a string, not this array"],
        ),
        case(
            "an FMU input mapped to no variable",
            with("[components.fmu.plant.inputs]\nu1 = \"\"\n"),
            "components.fmu.plant.inputs.u1",
            &["names no variable of the unit"],
        ),
        case(
            "an FMU mapping of the trajectory",
            with("[components.fmu.trajectory]\ninputs = {}\n"),
            "",
            &["unknown field `trajectory`"],
        ),
        case(
            "a component of an unknown role",
            with("[components]\nobserver = \"pd.py:Pd\"\n"),
            "",
            &["unknown field `observer`"],
        ),
        case(
            "unknown nested key",
            edited("k1 = 10.0", "k1 = 10.0\nk3 = 1.0"),
            "",
            &["unknown field `k3`"],
        ),
        case(
            "unknown noise channel",
            with("[noise.eta4]\nsigma = 0.1\nseed = 1\n"),
            "",
            &["unknown field `eta4`", "`eta1`, `eta2`, `eta3r`"],
        ),
        case(
            "missing key",
            edited("dt = 0.001", ""),
            "",
            &["missing field `dt`"],
        ),
        case(
            "missing nested key",
            edited("kx = 1.0", ""),
            "",
            &["missing field `kx`"],
        ),
        case(
            "array of the wrong length",
            edited(
                "zeta = [0.0, 0.0, 0.0, 0.0, 0.0]",
                "zeta = [0.0, 0.0, 0.0, 0.0]",
            ),
            "",
            &["zeta", "invalid length 4, expected an array of length 5"],
        ),
        case(
            "integer key given a fraction",
            edited("substeps = 4", "substeps = 4.5"),
            "",
            &["substeps = 4.5", "expected i64"],
        ),
        case(
            "ahat neither a pair nor a name",
            edited("ahat = [0.1, 0.9]", "ahat = [0.1]"),
            "",
            &["`controller.ahat` must be [a1, a2] (two numbers) or \"exact\""],
        ),
        case(
            "syntax error",
            edited("dt = 0.001", "dt = = 0.001"),
            "",
            &["TOML parse error at line 6"],
        ),
        // Values out of range: the message names the allowed range.
        case(
            "dt too large",
            edited("dt = 0.001", "dt = 0.5"),
            "dt",
            &["0.5 is out of range: allowed (0, 0.1] s"],
        ),
        case(
            "dt zero",
            edited("dt = 0.001", "dt = 0.0"),
            "dt",
            &["0 is out of range: allowed (0, 0.1] s"],
        ),
        case(
            "duration negative",
            edited("duration = 100.0", "duration = -1.0"),
            "duration",
            &["-1 is out of range: allowed [0.001, 1000000] s"],
        ),
        case(
            "substeps zero",
            edited("substeps = 4", "substeps = 0"),
            "substeps",
            &["0 is out of range: allowed 1 to 1000"],
        ),
        case(
            "negative gain",
            edited(
                "k = [10.0, 10.0, 10.0, 10.0, 10.0]",
                "k = [10.0, -10.0, 10.0, 10.0, 10.0]",
            ),
            "controller.k[1]",
            &["-10 is out of range: allowed [0, 1000000]"],
        ),
        case(
            "ahat out of range",
            edited("ahat = [0.1, 0.9]", "ahat = [0.1, 9.0]"),
            "controller.ahat[1]",
            &["9 is out of range: allowed [0, 5]"],
        ),
        case(
            "friction out of range",
            edited("a = [0.6, 0.4]", "a = [0.6, -0.4]"),
            "terrain[1].a[1]",
            &["-0.4 is out of range: allowed [0, 5]"],
        ),
        case(
            "negative time",
            edited("from = 40.0", "from = -5.0"),
            "terrain[1].from",
            &["-5 is out of range: allowed [0, "],
        ),
        case(
            "arm reference out of range",
            edited("arm = [2.0, 1.0]", "arm = [2.0, 10.0]"),
            "trajectory.arm[1]",
            &["10 is out of range: allowed [-6.28", "6.28", "] rad"],
        ),
        case(
            "noise sigma negative",
            with("[noise.eta1]\nsigma = -0.1\nseed = 1\n"),
            "noise.eta1.sigma",
            &["-0.1 is out of range: allowed [0, 10]"],
        ),
        case(
            "disturbance too large",
            with("[[disturbance]]\nfrom = 5.0\nforce = [1.0e9, 0.0, 0.0]\n"),
            "disturbance[0].force[0]",
            &["1000000000 is out of range: allowed [-100000, 100000] N"],
        ),
        // Non-finite numbers (TOML has nan and inf).
        case(
            "NaN gain",
            edited(
                "kd = [500.0, 500.0, 500.0, 500.0, 500.0]",
                "kd = [500.0, 500.0, nan, 500.0, 500.0]",
            ),
            "controller.kd[2]",
            &["NaN is out of range: allowed [0, 1000000]"],
        ),
        case(
            "NaN initial state",
            edited(
                "zeta = [0.0, 0.0, 0.0, 0.0, 0.0]",
                "zeta = [0.0, 0.0, nan, 0.0, 0.0]",
            ),
            "initial.zeta[2]",
            &["NaN is out of range: allowed [-100, 100]"],
        ),
        case(
            "NaN dt",
            edited("dt = 0.001", "dt = nan"),
            "dt",
            &["NaN is out of range"],
        ),
        case(
            "infinite gain",
            edited("k1 = 10.0", "k1 = inf"),
            "controller.k1",
            &["inf is out of range"],
        ),
        // Values of the right type and range that do not make a run.
        case(
            "duration not a whole number of steps",
            edited("duration = 100.0", "duration = 100.0005"),
            "duration",
            &["100.0005 s is not a whole number of steps of dt = 0.001 s"],
        ),
        case(
            "empty name",
            edited("name = \"paper\"", "name = \" \""),
            "name",
            &["must not be empty"],
        ),
        case(
            "unknown ahat name",
            edited("ahat = [0.1, 0.9]", "ahat = \"exakt\""),
            "controller.ahat",
            &["\"exakt\" is not allowed: give [a1, a2] or \"exact\""],
        ),
        case(
            "first terrain not at 0",
            edited(TERRAIN_0, "from = 1.0\na = [0.9, 0.1]"),
            "terrain[0].from",
            &["the terrain at the start: from = 0"],
        ),
        case(
            "terrain changes out of order",
            edited("from = 40.0", "from = 0.0"),
            "terrain[1].from",
            &["increasing order of time"],
        ),
        case(
            "no terrain",
            PAPER
                .split("[[terrain]]")
                .next()
                .expect("text before the terrain")
                .replacen("substeps = 4", "substeps = 4\nterrain = []", 1),
            "terrain",
            &["at least one entry"],
        ),
        case(
            "first segment not at 0",
            edited(SEGMENT_0_FROM, "from = 1.0\nkind = \"line\""),
            "trajectory.segments[0].from",
            &["the first segment starts at from = 0"],
        ),
        case(
            "first segment without a start",
            edited("start = [-10.0, -10.0]", ""),
            "trajectory.segments[0].start",
            &["missing: the first segment needs a start point"],
        ),
        case(
            "segments out of order",
            edited("from = 61.5", "from = 20.0"),
            "trajectory.segments[2].from",
            &["increasing order of time"],
        ),
        case(
            "unknown segment kind",
            edited("kind = \"arc\"", "kind = \"spiral\""),
            "trajectory.segments[1].kind",
            &["\"spiral\" is not a segment kind: allowed \"line\", \"arc\""],
        ),
        case(
            "line without motion",
            edited("velocity = [0.0, -1.0]", "velocity = [0.0, 0.0]"),
            "trajectory.segments[2].velocity",
            &["must not be zero"],
        ),
        case(
            "line without a velocity",
            edited("velocity = [0.0, -1.0]", ""),
            "trajectory.segments[2].velocity",
            &["missing: a line needs velocity"],
        ),
        case(
            "arc with zero rate",
            edited("rate = -0.1 ", "rate = 0.0 "),
            "trajectory.segments[1].rate",
            &["must not be zero"],
        ),
        case(
            "arc without a rate",
            edited("rate = -0.1 ", ""),
            "trajectory.segments[1].rate",
            &["missing: an arc needs rate"],
        ),
        case(
            "arc of radius 0",
            edited("center = [20.0, -20.0]", "center = [20.0, -10.0]"),
            "trajectory.segments[1].center",
            &["its radius would be 0"],
        ),
        case(
            "key of another segment kind",
            edited("rate = -0.1 ", "rate = -0.1\nvelocity = [1.0, 0.0] "),
            "trajectory.segments[1].velocity",
            &["not allowed for kind = \"arc\""],
        ),
        case(
            "noise ending before it starts",
            with("[noise.eta1]\nsigma = 0.1\nseed = 1\nfrom = 5.0\nto = 4.0\n"),
            "noise.eta1.to",
            &["4 s must be after from = 5 s"],
        ),
        case(
            "disturbance ending as it starts",
            with("[[disturbance]]\nfrom = 5.0\nto = 5.0\nforce = [1.0, 0.0, 0.0]\n"),
            "disturbance[0].to",
            &["5 s must be after from = 5 s"],
        ),
        // Fault tables.
        case(
            "unknown fault kind",
            with("[[faults]]\nkind = \"meteor\"\nfrom = 1.0\n"),
            "faults[0].kind",
            &["\"meteor\" is not a fault kind", "\"link-delay\"", "\"joint-limit\""],
        ),
        case(
            "unknown fault key",
            with("[[faults]]\nkind = \"saturation\"\nlimit = 5.0\nfrom = 1.0\ncolour = 2\n"),
            "",
            &["unknown field `colour`", "`probability`"],
        ),
        case(
            "unknown link",
            with("[[faults]]\nkind = \"link-loss\"\nlink = \"radio\"\nprobability = 0.1\nseed = 1\nfrom = 1.0\n"),
            "",
            &["unknown variant `radio`", "`state`", "`control`"],
        ),
        case(
            "unknown measurement",
            with("[[faults]]\nkind = \"sensor-stuck\"\nmeasurement = \"heading\"\nfrom = 1.0\n"),
            "",
            &["unknown variant `heading`", "`theta`"],
        ),
        case(
            "fault parameter missing",
            with("[[faults]]\nkind = \"link-loss\"\nlink = \"state\"\nprobability = 0.1\nfrom = 1.0\n"),
            "faults[0].seed",
            &["missing: a link-loss fault needs link, probability, seed"],
        ),
        case(
            "fault target missing",
            with("[[faults]]\nkind = \"drive-loss\"\nfrom = 1.0\n"),
            "faults[0].side",
            &["missing: a drive-loss fault needs side"],
        ),
        case(
            "fault parameter of another kind",
            with("[[faults]]\nkind = \"saturation\"\nlimit = 5.0\nside = \"left\"\nfrom = 1.0\n"),
            "faults[0].side",
            &["not allowed for kind = \"saturation\""],
        ),
        case(
            "loss probability above 1",
            with("[[faults]]\nkind = \"link-loss\"\nlink = \"state\"\nprobability = 1.5\nseed = 1\nfrom = 1.0\n"),
            "faults[0].probability",
            &["1.5 is out of range: allowed [0, 1]"],
        ),
        case(
            "delay too long",
            with("[[faults]]\nkind = \"link-delay\"\nlink = \"control\"\nsteps = 10001\nfrom = 1.0\n"),
            "faults[0].steps",
            &["10001 is out of range: allowed 0 to 10000"],
        ),
        case(
            "no joint 3",
            with("[[faults]]\nkind = \"joint-limit\"\njoint = 3\nlimit = 5.0\nfrom = 1.0\n"),
            "faults[0].joint",
            &["3 is out of range: allowed 1 to 2"],
        ),
        case(
            "fault without a start",
            with("[[faults]]\nkind = \"saturation\"\nlimit = 5.0\n"),
            "faults[0].from",
            &["missing: a fault needs from"],
        ),
        case(
            "fault ending before it starts",
            with("[[faults]]\nkind = \"saturation\"\nlimit = 5.0\nfrom = 10.0\nto = 5.0\n"),
            "faults[0].to",
            &["5 s must be after from = 10 s"],
        ),
        case(
            "overlapping faults of one target",
            with("[[faults]]\nkind = \"drive-loss\"\nside = \"left\"\nfrom = 10.0\nto = 20.0\n\n\
                  [[faults]]\nkind = \"drive-loss\"\nside = \"right\"\nfrom = 15.0\n\n\
                  [[faults]]\nkind = \"drive-loss\"\nside = \"left\"\nfrom = 19.0\n"),
            "faults[2].from",
            &["overlaps faults[0], a drive-loss fault on the same target"],
        ),
    ]
}

#[test]
fn the_unedited_file_is_valid() {
    let sc = skidsim_scenario::parse(PAPER).expect("paper.toml parses");
    assert_eq!(sc.steps, 100_000);
}

#[test]
fn each_kind_of_error_names_its_key() {
    for c in cases() {
        let e = skidsim_scenario::parse(&c.text)
            .err()
            .unwrap_or_else(|| panic!("{}: accepted", c.what));
        let message = e.to_string();
        assert_eq!(e.key, c.key, "{}: key of {message}", c.what);
        if !c.key.is_empty() {
            assert!(
                message.starts_with(&format!("`{}`: ", c.key)),
                "{}: {message}",
                c.what
            );
        }
        for s in c.says {
            assert!(message.contains(s), "{}: {message:?} lacks {s:?}", c.what);
        }
    }
}

#[test]
fn a_file_error_names_the_file() {
    let dir = tempfile::tempdir().expect("temporary folder");
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, edited("dt = 0.001", "dt = 0.5")).expect("written");
    let message = skidsim_scenario::load(&path)
        .expect_err("rejected")
        .to_string();
    assert!(message.starts_with("`dt`: "), "{message}");
    assert!(message.contains(&path.display().to_string()), "{message}");
    let missing = dir.path().join("missing.toml");
    let message = skidsim_scenario::load(&missing)
        .expect_err("rejected")
        .to_string();
    assert!(
        message.contains("cannot read") && message.contains("missing.toml"),
        "{message}"
    );
}

/// The paper scenario with every optional numeric key present too (a disturbance with an end,
/// every noise channel with a start and an end), so that the walks below reach every key.
/// A fault table of every kind.
const EVERY_FAULT: &str = "\
    [[faults]]\nkind = \"link-delay\"\nlink = \"state\"\nsteps = 3\nfrom = 1.0\nto = 2.0\n\n\
    [[faults]]\nkind = \"link-loss\"\nlink = \"control\"\nprobability = 0.1\nseed = 4\nfrom = 1.0\n\
    to = 2.0\n\n\
    [[faults]]\nkind = \"sensor-stuck\"\nmeasurement = \"x\"\nfrom = 1.0\n\n\
    [[faults]]\nkind = \"sensor-bias\"\nmeasurement = \"theta\"\nbias = 0.1\nfrom = 1.0\nto = 2.0\n\n\
    [[faults]]\nkind = \"sensor-noise\"\nmeasurement = \"dq1\"\nsigma = 0.1\nseed = 5\nfrom = 1.0\n\
    to = 2.0\n\n\
    [[faults]]\nkind = \"saturation\"\nlimit = 100.0\nfrom = 1.0\nto = 2.0\n\n\
    [[faults]]\nkind = \"drive-loss\"\nside = \"right\"\nfrom = 1.0\nto = 2.0\n\n\
    [[faults]]\nkind = \"joint-limit\"\njoint = 2\nlimit = 100.0\nfrom = 1.0\nto = 2.0\n";

fn full() -> String {
    let mut text = with(&format!(
        "[[disturbance]]\nfrom = 5.0\nto = 6.0\nforce = [1.0, -2.0, 3.0]\n\n\
         [noise.eta1]\nsigma = 0.1\nseed = 1\nfrom = 1.0\nto = 2.0\n\n\
         [noise.eta2]\nsigma = 0.1\nseed = 2\nfrom = 1.0\nto = 2.0\n\n\
         [noise.eta3r]\nsigma = 0.1\nseed = 3\nfrom = 1.0\nto = 2.0\n\n\
         {EVERY_FAULT}"
    ));
    text.push('\n');
    text
}

/// Every float of a TOML document, with its dotted key as the validator names it
/// (`controller.kd[2]`, `terrain[1].a[0]`, `trajectory.segments[1].rate`).
fn float_keys(value: &toml::Value, key: String, out: &mut Vec<String>) {
    match value {
        toml::Value::Float(_) => out.push(key),
        toml::Value::Table(t) => {
            for (k, v) in t {
                let sub = if key.is_empty() {
                    k.clone()
                } else {
                    format!("{key}.{k}")
                };
                float_keys(v, sub, out);
            }
        }
        toml::Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                float_keys(v, format!("{key}[{i}]"), out);
            }
        }
        _ => {}
    }
}

/// The value at a dotted key as [`float_keys`] writes them.
fn at<'a>(doc: &'a mut toml::Value, key: &str) -> &'a mut toml::Value {
    let mut v = doc;
    for part in key.split('.') {
        let (name, indices) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        v = v.get_mut(name).expect("key exists");
        for index in indices.split(['[', ']']).filter(|s| !s.is_empty()) {
            v = v
                .get_mut(index.parse::<usize>().unwrap())
                .expect("index exists");
        }
    }
    v
}

/// NaN, +inf, −inf and a value beyond every range in each float key of the scenario file, one
/// at a time: each is refused naming that key, the value and the allowed range.
#[test]
fn every_float_key_refuses_nan_infinities_and_out_of_range_values_naming_key_value_and_range() {
    let text = full();
    let doc: toml::Value = toml::from_str(&text).unwrap();
    skidsim_scenario::parse(&text).expect("the full scenario is valid");
    let mut keys = Vec::new();
    float_keys(&doc, String::new(), &mut keys);
    assert!(keys.len() >= 60, "only {} float keys found", keys.len());
    for key in &keys {
        for (value, shown) in [
            (f64::NAN, "NaN"),
            (f64::INFINITY, "inf"),
            (f64::NEG_INFINITY, "-inf"),
            (-1.0e7, "-10000000"),
        ] {
            let mut bad = doc.clone();
            *at(&mut bad, key) = toml::Value::Float(value);
            let bad_text = toml::to_string(&bad).unwrap();
            let e = skidsim_scenario::parse(&bad_text)
                .err()
                .unwrap_or_else(|| panic!("{key} = {shown} accepted"));
            let message = e.to_string();
            assert_eq!(e.key, *key, "{key} = {shown}: {message}");
            assert!(
                message.contains(&format!("{shown} is out of range: allowed ")),
                "{key} = {shown}: {message}"
            );
        }
    }
}

/// The integer keys: a float, or an integer out of range, is refused naming the key.
#[test]
fn integer_keys_refuse_nan_and_out_of_range_values_naming_the_key() {
    let text = full();
    let doc: toml::Value = toml::from_str(&text).unwrap();
    for key in [
        "substeps",
        "noise.eta1.seed",
        "noise.eta2.seed",
        "noise.eta3r.seed",
        "faults[0].steps",
        "faults[1].seed",
        "faults[4].seed",
        "faults[7].joint",
    ] {
        for bad_value in [toml::Value::Float(f64::NAN), toml::Value::Integer(-1)] {
            let mut bad = doc.clone();
            *at(&mut bad, key) = bad_value.clone();
            let message = skidsim_scenario::parse(&toml::to_string(&bad).unwrap())
                .expect_err("refused")
                .to_string();
            let last = key.rsplit('.').next().unwrap();
            assert!(message.contains(last), "{key} = {bad_value}: {message}");
        }
    }
}

/// Every field of every event kind: NaN, infinities and values beyond the range are refused,
/// naming the field, the value and the range; the range's ends are accepted.
#[test]
fn every_event_field_refuses_nan_infinities_and_out_of_range_values() {
    use skidsim_model::events::{validate_events, Event, ScheduledEvent};
    use skidsim_model::noise::{NoiseChannel, NoiseSpec};
    use skidsim_model::terrain::Friction;
    type Make = fn(f64) -> Event;
    use skidsim_model::faults::{Fault, Link, Measurement};
    let fields: [(&str, Make, f64, f64); 11] = [
        ("a1", |v| Event::Terrain(Friction::new(v, 0.5)), 0.0, 5.0),
        ("a2", |v| Event::Terrain(Friction::new(0.5, v)), 0.0, 5.0),
        ("force[0]", |v| Event::Disturbance([v, 0.0, 0.0]), -1e5, 1e5),
        ("force[1]", |v| Event::Disturbance([0.0, v, 0.0]), -1e5, 1e5),
        ("force[2]", |v| Event::Disturbance([0.0, 0.0, v]), -1e5, 1e5),
        (
            "sigma",
            |v| Event::Noise {
                channel: NoiseChannel::Eta2,
                spec: NoiseSpec { sigma: v, seed: 9 },
            },
            0.0,
            10.0,
        ),
        (
            "probability",
            |v| {
                Event::Fault(Fault::LinkLoss {
                    link: Link::Control,
                    probability: v,
                    seed: 1,
                })
            },
            0.0,
            1.0,
        ),
        (
            "bias",
            |v| {
                Event::Fault(Fault::SensorBias {
                    measurement: Measurement::Theta,
                    bias: v,
                })
            },
            -1e3,
            1e3,
        ),
        (
            "sigma",
            |v| {
                Event::Fault(Fault::SensorNoise {
                    measurement: Measurement::Eta1,
                    sigma: v,
                    seed: 2,
                })
            },
            0.0,
            10.0,
        ),
        (
            "limit",
            |v| Event::Fault(Fault::Saturation { limit: v }),
            0.0,
            1e5,
        ),
        (
            "limit",
            |v| Event::Fault(Fault::JointLimit { joint: 2, limit: v }),
            0.0,
            1e5,
        ),
    ];
    for (name, make, lo, hi) in fields {
        assert!(
            make(lo).validate().is_ok() && make(hi).validate().is_ok(),
            "{name}"
        );
        for v in [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            hi * 1.000001,
            lo - 1.0,
            f64::MAX,
        ] {
            let why = make(v).validate().expect_err(name);
            assert!(
                why.contains(&format!(
                    "{name} = {v} is out of range: allowed [{lo}, {hi}]"
                )),
                "{name} = {v}: {why}"
            );
            let log = [
                ScheduledEvent {
                    step: 0,
                    event: make(lo),
                },
                ScheduledEvent {
                    step: 77,
                    event: make(v),
                },
            ];
            let why = validate_events(&log).expect_err("a bad log is refused");
            assert!(
                why.starts_with("events[1] (step 77): ") && why.contains(name),
                "{why}"
            );
        }
    }
    // The integer fields of faults, from the network, are range-checked too.
    use skidsim_model::faults::FaultSlot;
    for (event, says) in [
        (
            Event::Fault(Fault::LinkDelay {
                link: Link::State,
                steps: 10_001,
            }),
            "steps = 10001 is out of range: allowed 0 to 10000",
        ),
        (
            Event::Fault(Fault::JointLimit {
                joint: 0,
                limit: 1.0,
            }),
            "joint = 0 is out of range: allowed 1 to 2",
        ),
        (
            Event::ClearFault(FaultSlot::JointLimit(3)),
            "joint = 3 is out of range: allowed 1 to 2",
        ),
    ] {
        assert_eq!(event.validate().unwrap_err(), says);
    }
}

#[test]
fn components_are_named_relative_to_the_scenario_file() {
    let dir = std::env::temp_dir().join(format!("skidsim-components-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("pd.toml");
    std::fs::write(
        &path,
        with(
            "[components]\ncontroller = \"laws/pd.py:Pd\"\nplant = \"plants/kin.fmu\"\n\
             trajectory = \"/abs/eight.py:Eight\"\n\
             [components.fmu.plant.parameters]\nki_x = 20.0\n",
        ),
    )
    .unwrap();
    assert!(skidsim_scenario::load(&path).is_ok());
    let components = skidsim_scenario::components(&path).unwrap();
    let controller = components.controller.unwrap();
    assert_eq!(controller.file, dir.join("laws/pd.py"));
    assert_eq!(controller.class.as_deref(), Some("Pd"));
    let plant = components.plant.unwrap();
    assert_eq!(
        (plant.file, plant.class.as_deref()),
        (dir.join("plants/kin.fmu"), None)
    );
    // An absolute path stays as it is.
    let trajectory = components.trajectory.unwrap();
    assert_eq!(trajectory.file, std::path::PathBuf::from("/abs/eight.py"));
    std::fs::remove_dir_all(&dir).unwrap();
}
