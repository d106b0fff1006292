//! `skidsim diff A B`: where two runs part. Streams both runs' samples (samples.parquet where a
//! folder has it, else samples.csv) a row at a time in one pass — two samples.csv are compared
//! as raw lines and only those that differ are parsed — and reports the first
//! step that differs (its columns, both values and the difference), the last checkpoint at or
//! before it (to resume there and look), how many rows differ and the largest difference of
//! each column over the run.
//!
//! Runs are compared only if they are of one scenario: where both folders hold the
//! `scenario.toml` a run writes, the two must be equal in everything but their `[[faults]]`
//! (and their names and descriptions), so that a faulted case diffs against the undisturbed
//! run while runs of different scenarios are refused.
//!
//! Exit codes: 0 identical, 1 the runs differ, 2 bad input (the message names the file).

use std::fmt;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};
use serde::Serialize;
use skidsim_model::events::Event;
use skidsim_model::sample::Sample;
use skidsim_model::scenario::Scenario;

use crate::cli::DiffArgs;
use crate::formats::{samples_file, Format};
use crate::read_back::SampleRows;

const N: usize = Sample::COLUMNS.len();
const T: usize = crate::columns::column("t");

pub fn diff(args: &DiffArgs) -> ExitCode {
    let to_stdout = args.json.as_deref() == Some(Path::new("-"));
    let (result, code) = match compare(&args.a, &args.b) {
        Ok(report) => {
            let code = if report.identical { 0 } else { 1 };
            (Ok(report), code)
        }
        Err(e) => (Err(format!("{e:#}")), 2),
    };
    if let Some(path) = &args.json {
        let written = match &result {
            Ok(report) => write_json(path, report),
            Err(e) => write_json(path, &serde_json::json!({ "error": e })),
        };
        if let Err(e) = written {
            eprintln!("error: {e:#}");
            return ExitCode::from(2);
        }
    }
    match &result {
        Ok(report) if !to_stdout => {
            // A closed stdout (`| head`) must not turn a difference into a failure.
            let _ = write!(std::io::stdout().lock(), "{report}");
        }
        Ok(_) => {}
        Err(e) => eprintln!("error: {e}"),
    }
    ExitCode::from(code)
}

fn write_json(path: &Path, json: &impl Serialize) -> anyhow::Result<()> {
    let write = |out: &mut dyn Write| -> std::io::Result<()> {
        serde_json::to_writer_pretty(&mut *out, json)?;
        writeln!(out)?;
        out.flush()
    };
    if path == Path::new("-") {
        let _ = write(&mut std::io::stdout().lock());
        return Ok(());
    }
    let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    write(&mut BufWriter::new(file)).with_context(|| format!("cannot write {}", path.display()))
}

/// What a run's output folder (or a bare samples.csv) holds.
struct Run {
    label: &'static str,
    /// The folder or file as given.
    given: PathBuf,
    samples: PathBuf,
    format: Format,
    summary: Option<RunSummary>,
    scenario: Option<Scenario>,
}

/// The parts of summary.json a comparison checks the file against.
struct RunSummary {
    path: PathBuf,
    rows: Option<u64>,
    every: Option<u64>,
    completed: bool,
    error: Option<String>,
}

impl Run {
    fn open(label: &'static str, path: &Path) -> anyhow::Result<(Run, Vec<String>)> {
        let mut notes = Vec::new();
        let meta = std::fs::metadata(path).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => {
                anyhow::anyhow!("{label}: no such file or folder: {}", path.display())
            }
            _ => anyhow::anyhow!("{label}: cannot read {}: {e}", path.display()),
        })?;
        if !meta.is_dir() {
            let format = match path.extension().and_then(|e| e.to_str()) {
                Some("parquet") => Format::Parquet,
                _ => Format::Csv,
            };
            notes.push(format!(
                "{label} is a bare {} ({}): no scenario.toml to check, the samples only are \
                 compared",
                format.file_name(),
                path.display()
            ));
            let run = Run {
                label,
                given: path.to_path_buf(),
                samples: path.to_path_buf(),
                format,
                summary: None,
                scenario: None,
            };
            return Ok((run, notes));
        }
        let Some((format, samples)) = samples_file(path) else {
            bail!(
                "{label}: {} holds neither a complete samples.parquet nor samples.csv: not the \
                 output folder of a run",
                path.display()
            );
        };
        let summary_path = path.join("summary.json");
        let summary = if summary_path.exists() {
            Some(RunSummary::read(&summary_path)?)
        } else {
            notes.push(format!(
                "{label}: {} has no summary.json (a run still going, or killed?): its rows are \
                 not checked against it",
                path.display()
            ));
            None
        };
        let scenario_path = path.join(crate::run::SCENARIO_FILE);
        let scenario = if scenario_path.exists() {
            let text = std::fs::read_to_string(&scenario_path)
                .with_context(|| format!("cannot read {}", scenario_path.display()))?;
            Some(
                skidsim_scenario::parse(&text)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", scenario_path.display()))?,
            )
        } else {
            notes.push(format!(
                "{label}: {} has no scenario.toml (a run older than `skidsim diff`): the \
                 scenarios are not compared, the samples only",
                path.display()
            ));
            None
        };
        let run = Run {
            label,
            given: path.to_path_buf(),
            samples,
            format,
            summary,
            scenario,
        };
        Ok((run, notes))
    }

    fn name(&self) -> String {
        format!("{} ({})", self.label, self.samples.display())
    }

    /// Checks the rows read against summary.json's count.
    fn check_rows(&self, rows: u64) -> anyhow::Result<()> {
        match &self.summary {
            Some(RunSummary {
                path,
                rows: Some(expected),
                ..
            }) if *expected != rows => bail!(
                "{} is truncated: it has {rows} rows where {} says {expected}",
                self.samples.display(),
                path.display()
            ),
            _ => Ok(()),
        }
    }
}

impl RunSummary {
    fn read(path: &Path) -> anyhow::Result<RunSummary> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let json: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a run summary (JSON)", path.display()))?;
        if !json.is_object() {
            bail!("{} is not a run summary", path.display());
        }
        Ok(RunSummary {
            path: path.to_path_buf(),
            rows: json["rows"].as_u64(),
            every: json["every"].as_u64(),
            completed: json["completed"] != false,
            error: json["error"].as_str().map(str::to_string),
        })
    }
}

/// The comparison, as printed and as written with `--json`.
#[derive(Serialize)]
struct Report {
    a: PathBuf,
    b: PathBuf,
    identical: bool,
    /// Rows in both files (compared).
    rows: u64,
    /// Steps between rows (`--every` of the runs).
    every: Option<u64>,
    /// Rows in both files whose values differ.
    differing_rows: u64,
    notes: Vec<String>,
    first: Option<FirstDifference>,
    /// The last checkpoint at or before the first difference.
    checkpoint: Option<Checkpoint>,
    /// Why no checkpoint is named, if none is.
    checkpoint_note: Option<String>,
    /// The largest difference of each column that differs, over the run.
    columns: Vec<ColumnReport>,
    /// One run ended before the other (its run stopped).
    ended: Option<Ended>,
}

#[derive(Serialize)]
struct FirstDifference {
    step: u64,
    t: f64,
    line: u64,
    columns: Vec<ColumnAt>,
}

#[derive(Serialize)]
struct ColumnAt {
    column: &'static str,
    a: f64,
    b: f64,
    abs: f64,
    rel: f64,
}

#[derive(Serialize)]
struct Checkpoint {
    step: u64,
    t: f64,
}

#[derive(Serialize, Clone)]
struct ColumnReport {
    column: &'static str,
    /// Rows in which this column differs.
    rows: u64,
    /// The largest |A − B|, and where.
    max_abs: f64,
    step: u64,
    t: f64,
    a: f64,
    b: f64,
    rel: f64,
}

#[derive(Serialize)]
struct Ended {
    /// "A" or "B": the run whose samples end first.
    run: &'static str,
    /// The step of its last row (none: no rows).
    last_step: Option<u64>,
    /// The step of the first row it lacks.
    missing_step: u64,
    error: Option<String>,
    /// Rows of the other run after its end.
    rows_only_in_other: u64,
}

/// |a − b| and |a − b| / max(|a|, |b|) (0 for two zeros); a NaN difference counts as infinite.
fn differences(a: f64, b: f64) -> (f64, f64) {
    let abs = (a - b).abs();
    let abs = if abs.is_nan() { f64::INFINITY } else { abs };
    let scale = a.abs().max(b.abs());
    let rel = if abs == 0.0 {
        0.0
    } else if scale.is_finite() && scale > 0.0 {
        abs / scale
    } else {
        f64::INFINITY
    };
    (abs, rel)
}

fn compare(a: &Path, b: &Path) -> anyhow::Result<Report> {
    let (run_a, mut notes) = Run::open("A", a)?;
    let (run_b, notes_b) = Run::open("B", b)?;
    notes.extend(notes_b);
    let scenario = same_scenario(&run_a, &run_b, &mut notes)?;
    let mut tally = Tally::new(scenario, same_every(&run_a, &run_b)?);
    let ended = tally.stream(&run_a, &run_b)?;
    let parts = tally
        .first
        .as_ref()
        .map(|f| f.step)
        .or(ended.as_ref().map(|e| e.missing_step));
    let (checkpoint, checkpoint_note) = match parts {
        Some(step) => checkpoint_before(step, scenario),
        None => (None, None),
    };
    Ok(Report {
        a: run_a.samples.clone(),
        b: run_b.samples.clone(),
        identical: tally.first.is_none() && ended.is_none(),
        rows: tally.rows,
        every: tally.every,
        differing_rows: tally.differing_rows,
        notes,
        first: tally.first,
        checkpoint,
        checkpoint_note,
        columns: tally.columns.into_iter().flatten().collect(),
        ended,
    })
}

/// The scenario of both runs, if known: refused if their scenarios differ in more than their
/// `[[faults]]`.
fn same_scenario<'a>(
    run_a: &'a Run,
    run_b: &'a Run,
    notes: &mut Vec<String>,
) -> anyhow::Result<Option<&'a Scenario>> {
    let (Some(sa), Some(sb)) = (&run_a.scenario, &run_b.scenario) else {
        return Ok(run_a.scenario.as_ref().or(run_b.scenario.as_ref()));
    };
    let differ = scenario_differences(sa, sb);
    if !differ.is_empty() {
        bail!(
            "A ({}) and B ({}) are runs of different scenarios: they differ in {}; only their \
             [[faults]] may differ",
            run_a.given.display(),
            run_b.given.display(),
            differ.join(", ")
        );
    }
    if faults_of(sa) != faults_of(sb) {
        notes.push("the scenarios differ in their [[faults]] only".into());
    }
    Ok(Some(sa))
}

/// The steps between rows, where both summaries give it: it must be the same.
fn same_every(run_a: &Run, run_b: &Run) -> anyhow::Result<Option<u64>> {
    let (Some(sa), Some(sb)) = (&run_a.summary, &run_b.summary) else {
        return Ok(None);
    };
    match (sa.every, sb.every) {
        (Some(ea), Some(eb)) if ea != eb => bail!(
            "the runs keep different rows: A {} ({}), B {} ({}): record \
             both with the same --every",
            stride(ea),
            sa.path.display(),
            stride(eb),
            sb.path.display()
        ),
        (ea, _) => Ok(ea),
    }
}

/// The last checkpoint at or before `step`, or why there is none to name.
fn checkpoint_before(
    step: u64,
    scenario: Option<&Scenario>,
) -> (Option<Checkpoint>, Option<String>) {
    match scenario {
        None => (
            None,
            Some("no scenario.toml gives checkpoint_every: no checkpoint to name".into()),
        ),
        Some(s) if s.checkpoint_every == 0 => (
            None,
            Some("the scenario saves no checkpoints (checkpoint_every = 0)".into()),
        ),
        Some(s) => {
            let at = step / s.checkpoint_every * s.checkpoint_every;
            let checkpoint = Checkpoint {
                step: at,
                t: s.time_of(at),
            };
            (Some(checkpoint), None)
        }
    }
}

/// What the pass over both files finds.
struct Tally<'a> {
    scenario: Option<&'a Scenario>,
    every: Option<u64>,
    /// Whether `every` came from the summaries (else from A's second row).
    every_known: bool,
    rows: u64,
    last_step: Option<u64>,
    differing_rows: u64,
    first: Option<FirstDifference>,
    /// Per column, once it differed.
    columns: Vec<Option<ColumnReport>>,
}

impl<'a> Tally<'a> {
    fn new(scenario: Option<&'a Scenario>, every: Option<u64>) -> Tally<'a> {
        Tally {
            scenario,
            every,
            every_known: every.is_some(),
            rows: 0,
            last_step: None,
            differing_rows: 0,
            first: None,
            columns: vec![None; N],
        }
    }

    /// The one pass: rows compared (raw lines between two samples.csv), the differing ones
    /// parsed. Returns how one file ended before the other, if it did.
    fn stream(&mut self, run_a: &Run, run_b: &Run) -> anyhow::Result<Option<Ended>> {
        let mut ra = SampleRows::open(run_a.format, &run_a.samples)?;
        let mut rb = SampleRows::open(run_b.format, &run_b.samples)?;
        loop {
            let (more_a, more_b) = (ra.advance()?, rb.advance()?);
            if !(more_a && more_b) {
                if !(more_a || more_b) {
                    run_a.check_rows(self.rows)?;
                    run_b.check_rows(self.rows)?;
                    return Ok(None);
                }
                let missing_step = self.rows * self.every.unwrap_or(1);
                let runs = [(run_a, &mut ra), (run_b, &mut rb)];
                return one_ends(runs, more_b, self.rows, self.last_step, missing_step).map(Some);
            }
            let step = self.next_step(&ra)?;
            if !same_row(&ra, &rb) {
                self.differing_line(&ra, &rb, step, [run_a, run_b])?;
            }
        }
    }

    /// The step of A's new row, checked against the order of the rows.
    fn next_step(&mut self, ra: &SampleRows) -> anyhow::Result<u64> {
        let step = ra.step()?;
        let expected = match (self.rows, self.every) {
            (0, _) => 0,
            (_, Some(e)) => self.rows * e,
            (_, None) => {
                // The second row gives the stride of a file without a summary.
                if step > 0 {
                    self.every = Some(step);
                }
                step.max(1)
            }
        };
        if step != expected {
            bail!(out_of_order(ra, step, expected));
        }
        self.last_step = Some(step);
        self.rows += 1;
        Ok(step)
    }

    /// Parses two rows of `step` that differ and tallies their values that differ.
    fn differing_line(
        &mut self,
        ra: &SampleRows,
        rb: &SampleRows,
        step: u64,
        [run_a, run_b]: [&Run; 2],
    ) -> anyhow::Result<()> {
        let step_b = rb.step()?;
        if step_b != step {
            if self.rows == 2 && !self.every_known && step_b > 0 {
                bail!(
                    "the files keep different rows: {} {}, {} {} \
                     (line {}): compare runs recorded with the same --every",
                    run_a.name(),
                    stride(step),
                    run_b.name(),
                    stride(step_b),
                    rb.line_no()
                );
            }
            bail!(out_of_order(rb, step_b, step));
        }
        let differing = differing_values(ra, rb)?;
        let t = match self.scenario {
            Some(s) => s.time_of(step),
            None => {
                let mut values = [0.0; N];
                ra.values(&mut values)?;
                values[T]
            }
        };
        let mut at = Vec::new();
        for (i, x, y) in differing {
            let (abs, rel) = differences(x, y);
            let column = Sample::COLUMNS[i];
            at.push(ColumnAt {
                column,
                a: x,
                b: y,
                abs,
                rel,
            });
            let entry = &mut self.columns[i];
            let rows = entry.as_ref().map_or(0, |c| c.rows) + 1;
            match entry {
                Some(c) if abs <= c.max_abs => c.rows = rows,
                _ => {
                    *entry = Some(ColumnReport {
                        column,
                        rows,
                        max_abs: abs,
                        step,
                        t,
                        a: x,
                        b: y,
                        rel,
                    })
                }
            }
        }
        // Text that differs with values that do not is another spelling of the same numbers.
        if !at.is_empty() {
            self.differing_rows += 1;
            if self.first.is_none() {
                self.first = Some(FirstDifference {
                    step,
                    t,
                    line: ra.line_no(),
                    columns: at,
                });
            }
        }
        Ok(())
    }
}

fn out_of_order(reader: &SampleRows, step: u64, expected: u64) -> String {
    format!(
        "{}: the row of step {step} where step {expected} was expected (rows out of step order, \
         or missing)",
        reader.position()
    )
}

/// Whether the rows last read hold the same values: the same text of two samples.csv, else the
/// same bits.
fn same_row(ra: &SampleRows, rb: &SampleRows) -> bool {
    match (ra, rb) {
        (SampleRows::Csv(a), SampleRows::Csv(b)) => a.line() == b.line(),
        _ => differing_values(ra, rb).is_ok_and(|d| d.is_empty()),
    }
}

/// The columns whose values differ in the rows last read, with both values. Between two
/// samples.csv only the fields whose text differs are parsed.
fn differing_values(ra: &SampleRows, rb: &SampleRows) -> anyhow::Result<Vec<(usize, f64, f64)>> {
    let mut out = Vec::new();
    if let (SampleRows::Csv(a), SampleRows::Csv(b)) = (ra, rb) {
        let (fa, fb) = (a.fields()?, b.fields()?);
        for (i, (xa, xb)) in fa.iter().zip(&fb).take(N).enumerate() {
            if xa != xb {
                let (x, y) = (a.value(i, xa)?, b.value(i, xb)?);
                if x.to_bits() != y.to_bits() {
                    out.push((i, x, y));
                }
            }
        }
        return Ok(out);
    }
    let (mut va, mut vb) = ([0.0; N], [0.0; N]);
    ra.values(&mut va)?;
    rb.values(&mut vb)?;
    for (i, (x, y)) in va.into_iter().zip(vb).enumerate() {
        if x.to_bits() != y.to_bits() {
            out.push((i, x, y));
        }
    }
    Ok(out)
}

/// One file ended, the other goes on (`b_goes_on`: B does): a run that stopped early (its
/// summary says so and counts its rows) is a difference; anything else a truncated file.
fn one_ends(
    runs: [(&Run, &mut SampleRows); 2],
    b_goes_on: bool,
    rows: u64,
    last_step: Option<u64>,
    missing_step: u64,
) -> anyhow::Result<Ended> {
    let [(run_a, ra), (run_b, rb)] = runs;
    let ((short, _), (long, long_reader)) = if b_goes_on {
        ((run_a, ra), (run_b, rb))
    } else {
        ((run_b, rb), (run_a, ra))
    };
    let line = long_reader.line_no();
    let mut extra = 1;
    while long_reader.advance()? {
        extra += 1;
    }
    short.check_rows(rows)?;
    long.check_rows(rows + extra)?;
    let ends = match last_step {
        Some(step) => format!("after step {step}"),
        None => "after its header".into(),
    };
    match &short.summary {
        Some(summary) if !summary.completed => Ok(Ended {
            run: short.label,
            last_step,
            missing_step,
            error: summary.error.clone(),
            rows_only_in_other: extra,
        }),
        _ => bail!(
            "{} ends first, {ends}, where {} goes on (line {line}): a truncated file, or runs of \
             different lengths",
            short.name(),
            long.name()
        ),
    }
}

/// A scenario's events of a kind, each at its time (so that runs of one `from` with different
/// dt compare equal), to the nanosecond.
fn events_of(scenario: &Scenario, kind: fn(&Event) -> bool) -> Vec<(i64, Event)> {
    let at = |step: u64| (scenario.time_of(step) * 1e9).round() as i64;
    scenario
        .events
        .iter()
        .filter(|e| kind(&e.event))
        .map(|e| (at(e.step), e.event))
        .collect()
}

fn faults_of(scenario: &Scenario) -> Vec<(i64, Event)> {
    events_of(scenario, |e| {
        matches!(e, Event::Fault(_) | Event::ClearFault(_))
    })
}

/// The keys in which two scenarios differ, each with both values, ignoring their names,
/// descriptions and `[[faults]]`. Times are compared in seconds, not in steps: a run of another
/// dt is reported as that, not as every event moved.
fn scenario_differences(a: &Scenario, b: &Scenario) -> Vec<String> {
    type Kind = fn(&Event) -> bool;
    let kinds: [(&str, Kind); 3] = [
        ("terrain changes", |e| matches!(e, Event::Terrain(_))),
        ("disturbance", |e| matches!(e, Event::Disturbance(_))),
        ("noise", |e| matches!(e, Event::Noise { .. })),
    ];
    let mut out = a.setting_differences(b);
    for (key, kind) in kinds {
        let (ea, eb) = (events_of(a, kind), events_of(b, kind));
        if ea != eb {
            out.push(format!("{key} ({ea:?} in A, {eb:?} in B)"));
        }
    }
    out
}

/// "every step", "every 10 steps".
fn stride(every: u64) -> String {
    match every {
        1 => "every step".into(),
        n => format!("every {n} steps"),
    }
}

/// A value as text: exact (the shortest text that parses back to it), in scientific notation
/// when plain digits would be long.
fn value(v: f64) -> String {
    if v == 0.0 || !v.is_finite() || (1e-4..1e9).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// A time for reading: k Δt to 9 decimals (1.4, not 1.4000000000000001); the JSON keeps it
/// exact.
fn seconds(t: f64) -> String {
    let text = format!("{t:.9}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    text.to_string()
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for note in &self.notes {
            writeln!(f, "note: {note}")?;
        }
        if self.identical {
            return writeln!(f, "identical: {} rows", self.rows);
        }
        if let Some(first) = &self.first {
            writeln!(
                f,
                "first difference at step {} (t = {} s, line {}), in {}:",
                first.step,
                seconds(first.t),
                first.line,
                match first.columns.len() {
                    1 => "1 column".to_string(),
                    n => format!("{n} columns"),
                }
            )?;
            writeln!(
                f,
                "  {:<12} {:>24} {:>24} {:>11} {:>11}",
                "column", "A", "B", "|A - B|", "relative"
            )?;
            for c in &first.columns {
                writeln!(
                    f,
                    "  {:<12} {:>24} {:>24} {:>11.3e} {:>11.3e}",
                    c.column,
                    value(c.a),
                    value(c.b),
                    c.abs,
                    c.rel
                )?;
            }
        }
        if let Some(e) = &self.ended {
            let other = if e.run == "A" { "B" } else { "A" };
            let last = e
                .last_step
                .map_or("before its first row".into(), |s| format!("after step {s}"));
            let why = e.error.as_deref().unwrap_or("its run did not complete");
            if self.first.is_none() {
                write!(f, "first difference at step {}: ", e.missing_step)?;
            }
            writeln!(
                f,
                "{} ends {last} ({why}); {other} has {} more rows",
                e.run, e.rows_only_in_other
            )?;
        }
        match (&self.checkpoint, &self.checkpoint_note) {
            (Some(c), _) => writeln!(
                f,
                "resume from the checkpoint at t = {} s (step {})",
                seconds(c.t),
                c.step
            )?,
            (None, Some(note)) => writeln!(f, "note: {note}")?,
            (None, None) => {}
        }
        writeln!(
            f,
            "differing rows: {} of {}{}",
            self.differing_rows,
            self.rows,
            self.every
                .filter(|&e| e > 1)
                .map_or(String::new(), |e| format!(" (a row {})", stride(e)))
        )?;
        if !self.columns.is_empty() {
            writeln!(f, "largest difference per column over the run:")?;
            writeln!(
                f,
                "  {:<12} {:>7} {:>11} {:>9} {:>10} {:>24} {:>24} {:>11}",
                "column", "rows", "max |A - B|", "at step", "t (s)", "A", "B", "relative"
            )?;
            for c in &self.columns {
                writeln!(
                    f,
                    "  {:<12} {:>7} {:>11.3e} {:>9} {:>10} {:>24} {:>24} {:>11.3e}",
                    c.column,
                    c.rows,
                    c.max_abs,
                    c.step,
                    seconds(c.t),
                    value(c.a),
                    value(c.b),
                    c.rel
                )?;
            }
        }
        Ok(())
    }
}
