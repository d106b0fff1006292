//! What a run achieved, accumulated while the samples stream past (no sample is kept): errors per
//! trajectory segment, peak inputs, the faults of the run with the errors while each was active,
//! and the robustness condition of docs/model.md §11 for the scenario.
//!
//! The faults are read from the samples' `faults` column, not from the scenario: so injected
//! faults and replayed event logs are covered, and what is listed is what the cores did.

use std::fmt;

use serde::{Serialize, Serializer};
use skidsim_model::faults::flags;
use skidsim_model::robustness::RobustnessReport;
use skidsim_model::sample::Sample;
use skidsim_model::scenario::Scenario;

use crate::columns::columns;

/// The tracking errors summarised per segment.
const ERRORS: [&str; 5] = ["e_x", "e_y", "e_theta", "e_q1", "e_q2"];
const ERROR_COLUMNS: [usize; 5] = columns(ERRORS);
/// The inputs whose peak magnitude over the run is reported.
const INPUTS: [&str; 5] = ["u1", "u2", "u_v", "tau1", "tau2"];
const INPUT_COLUMNS: [usize; 5] = columns(INPUTS);
const INPUT_UNITS: [&str; 5] = ["N m", "N m", "N", "N m", "N m"];
const FAULTS: usize = crate::columns::column("faults");
const T: usize = crate::columns::column("t");
const N: usize = Sample::COLUMNS.len();
/// The rows of ζ, which the robustness condition is stated on.
const ZETA_ROWS: [&str; 5] = ["eta1", "eta2", "eta3", "dq1", "dq2"];

/// Values keyed by their column names, in column order.
#[derive(Clone, Copy, Debug)]
pub struct Named<const N: usize> {
    names: &'static [&'static str; N],
    values: [f64; N],
}

impl<const N: usize> Serialize for Named<N> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_map(self.names.iter().zip(self.values))
    }
}

#[derive(Clone, bincode::Encode, bincode::Decode)]
struct SegmentAccumulator {
    from: f64,
    from_step: u64,
    samples: u64,
    max_abs: [f64; 5],
    sum_sq: [f64; 5],
}

/// Max |error| of each of [`ERRORS`] so far.
fn track_max(max_abs: &mut [f64; 5], values: &[f64; N]) {
    for (m, &c) in max_abs.iter_mut().zip(&ERROR_COLUMNS) {
        *m = m.max(values[c].abs());
    }
}

/// One interval in which a fault bit was set.
#[derive(Clone, Copy, bincode::Encode, bincode::Decode)]
struct FaultAccumulator {
    bit: u32,
    from: f64,
    from_step: u64,
    /// Time and step of the first sample without the bit, once seen.
    to: Option<(f64, u64)>,
    samples: u64,
    max_abs: [f64; 5],
    lost: u64,
}

/// For a loss fault, the bit that marks a lost message.
fn lost_bit(bit: u32) -> Option<u32> {
    match bit {
        flags::STATE_LOSS => Some(flags::STATE_LOST),
        flags::CONTROL_LOSS => Some(flags::CONTROL_LOST),
        _ => None,
    }
}

/// The streaming accumulator.
pub struct Stats {
    segments: Vec<SegmentAccumulator>,
    peak_abs: [f64; 5],
    /// Closed fault intervals, then the open ones (at most one per bit).
    faults: Vec<FaultAccumulator>,
    open: Vec<FaultAccumulator>,
    robustness: RobustnessReport,
}

/// What [`Stats`] accumulated from the samples so far, saved with a kept checkpoint so that a
/// fork from there goes on accumulating (the robustness report is the scenario's, not the
/// samples').
#[derive(bincode::Encode, bincode::Decode)]
pub struct StatsState {
    segments: Vec<SegmentAccumulator>,
    peak_abs: [f64; 5],
    faults: Vec<FaultAccumulator>,
    open: Vec<FaultAccumulator>,
}

impl Stats {
    pub fn new(scenario: &Scenario) -> Stats {
        Stats {
            segments: scenario
                .segments
                .iter()
                .map(|s| SegmentAccumulator {
                    from: s.from_time,
                    from_step: s.from_step,
                    samples: 0,
                    max_abs: [0.0; 5],
                    sum_sq: [0.0; 5],
                })
                .collect(),
            // NaN until a finite value arrives: a column a Python component leaves absent
            // (NaN, docs/components.md) has no peak, rather than a peak of 0.
            peak_abs: [f64::NAN; 5],
            faults: Vec::new(),
            open: Vec::new(),
            robustness: RobustnessReport::of(scenario),
        }
    }

    pub fn state(&self) -> StatsState {
        StatsState {
            segments: self.segments.clone(),
            peak_abs: self.peak_abs,
            faults: self.faults.clone(),
            open: self.open.clone(),
        }
    }

    /// The statistics of `scenario` that go on from `state`; an error if the state has not its
    /// segments.
    pub fn resume(scenario: &Scenario, state: StatsState) -> Result<Stats, String> {
        let fresh = Stats::new(scenario);
        let starts =
            |s: &[SegmentAccumulator]| -> Vec<u64> { s.iter().map(|a| a.from_step).collect() };
        if starts(&state.segments) != starts(&fresh.segments) {
            return Err(format!(
                "its statistics are of {} trajectory segments starting at steps {:?}, the \
                 scenario's {} start at {:?}",
                state.segments.len(),
                starts(&state.segments),
                fresh.segments.len(),
                starts(&fresh.segments)
            ));
        }
        Ok(Stats {
            segments: state.segments,
            peak_abs: state.peak_abs,
            faults: state.faults,
            open: state.open,
            ..fresh
        })
    }

    /// Adds the values of step `step`; `segment` counts from 1, as in the scenario's trajectory.
    pub fn add(&mut self, step: u64, segment: u32, values: &[f64; N]) {
        let acc = &mut self.segments[segment as usize - 1];
        acc.samples += 1;
        track_max(&mut acc.max_abs, values);
        for (sum, &c) in acc.sum_sq.iter_mut().zip(&ERROR_COLUMNS) {
            *sum += values[c] * values[c];
        }
        for (peak, &c) in self.peak_abs.iter_mut().zip(&INPUT_COLUMNS) {
            *peak = match values[c].abs() {
                v if peak.is_nan() => v,
                v => peak.max(v),
            };
        }
        self.add_faults(step, values);
    }

    fn add_faults(&mut self, step: u64, values: &[f64; N]) {
        let set = values[FAULTS] as u32;
        let (t, faults) = (values[T], &mut self.faults);
        self.open.retain(|f| {
            let ended = set & f.bit == 0;
            if ended {
                faults.push(FaultAccumulator {
                    to: Some((t, step)),
                    ..*f
                });
            }
            !ended
        });
        for (bit, _, _) in flags::FAULTS {
            if set & bit != 0 && !self.open.iter().any(|f| f.bit == bit) {
                self.open.push(FaultAccumulator {
                    bit,
                    from: t,
                    from_step: step,
                    to: None,
                    samples: 0,
                    max_abs: [0.0; 5],
                    lost: 0,
                });
            }
        }
        for f in &mut self.open {
            f.samples += 1;
            track_max(&mut f.max_abs, values);
            f.lost += lost_bit(f.bit).is_some_and(|b| set & b != 0) as u64;
        }
    }

    pub fn finish(self) -> StatsSummary {
        let segments = self
            .segments
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let reached = s.samples > 0;
                let named = |values| Named {
                    names: &ERRORS,
                    values,
                };
                SegmentSummary {
                    segment: i as u32 + 1,
                    from: s.from,
                    from_step: s.from_step,
                    samples: s.samples,
                    max_abs: reached.then(|| named(s.max_abs)),
                    rms: reached.then(|| named(s.sum_sq.map(|q| (q / s.samples as f64).sqrt()))),
                }
            })
            .collect();
        let warning = robustness_warning(&self.robustness);
        let mut faults: Vec<FaultSummary> = self
            .faults
            .iter()
            .chain(&self.open)
            .map(|f| {
                let (_, kind, target) = flags::FAULTS
                    .into_iter()
                    .find(|(bit, _, _)| *bit == f.bit)
                    .expect("intervals are opened for the bits of flags::FAULTS only");
                FaultSummary {
                    kind,
                    target: (!target.is_empty()).then_some(target),
                    from: f.from,
                    from_step: f.from_step,
                    to: f.to.map(|(t, _)| t),
                    to_step: f.to.map(|(_, k)| k),
                    samples: f.samples,
                    max_abs: Named {
                        names: &ERRORS,
                        values: f.max_abs,
                    },
                    lost: lost_bit(f.bit).map(|_| f.lost),
                }
            })
            .collect();
        faults.sort_by_key(|f| f.from_step);
        StatsSummary {
            segments,
            faults,
            peak_abs: Named {
                names: &INPUTS,
                values: self.peak_abs,
            },
            robustness: Robustness {
                rows: ZETA_ROWS,
                satisfied: self.robustness.is_satisfied(),
                report: self.robustness,
                warning,
            },
        }
    }
}

/// The platform rows are the first three of ζ, the arm rows the last two.
fn robustness_warning(r: &RobustnessReport) -> Option<String> {
    if r.is_satisfied() {
        return None;
    }
    let rows: Vec<String> = r
        .rows_below
        .iter()
        .map(|&i| format!("{} (K = {}, bound {:.1})", ZETA_ROWS[i], r.k[i], r.bound[i]))
        .collect();
    let parts: Vec<&str> = [
        ("platform", r.rows_below.iter().any(|&i| i < 3)),
        ("arm", r.rows_below.iter().any(|&i| i >= 3)),
    ]
    .into_iter()
    .filter_map(|(part, below)| below.then_some(part))
    .collect();
    Some(format!(
        "WARNING: the sliding gain K is below the robustness bound on {}: the {} is not expected \
         to converge to its reference (a bounded limit cycle instead; docs/model.md §11)",
        rows.join(", "),
        parts.join(" and ")
    ))
}

#[derive(Serialize)]
pub struct SegmentSummary {
    /// Counted from 1, as `Reference::segment`.
    pub segment: u32,
    /// Start time [s] as the scenario gives it.
    pub from: f64,
    pub from_step: u64,
    pub samples: u64,
    /// `None` for a segment the run did not reach.
    pub max_abs: Option<Named<5>>,
    pub rms: Option<Named<5>>,
}

/// One interval in which a fault was active, from its samples' `faults` flags.
#[derive(Serialize)]
pub struct FaultSummary {
    /// As in scenario files: "link-loss", "sensor-bias"…
    pub kind: &'static str,
    /// The link, side or joint; none for the sensor faults (flagged per kind) and saturation.
    pub target: Option<&'static str>,
    /// The time [s] and step of the first sample with the fault.
    pub from: f64,
    pub from_step: u64,
    /// The time and step of the first sample without it; none when it lasted to the end.
    pub to: Option<f64>,
    pub to_step: Option<u64>,
    pub samples: u64,
    /// Max |tracking error| over the interval.
    pub max_abs: Named<5>,
    /// For a link loss: the messages lost in the interval.
    pub lost: Option<u64>,
}

impl FaultSummary {
    /// "link-loss state", "saturation".
    pub fn label(&self) -> String {
        match self.target {
            Some(target) => format!("{} {target}", self.kind),
            None => self.kind.to_string(),
        }
    }
}

#[derive(Serialize)]
pub struct Robustness {
    /// Names of the rows of `bound` and `k`.
    pub rows: [&'static str; 5],
    #[serde(flatten)]
    pub report: RobustnessReport,
    pub satisfied: bool,
    pub warning: Option<String>,
}

#[derive(Serialize)]
pub struct StatsSummary {
    pub segments: Vec<SegmentSummary>,
    /// The fault intervals of the run, by start.
    pub faults: Vec<FaultSummary>,
    /// Peak |.| of each input over the run; u_v should be zero up to round-off.
    pub peak_abs: Named<5>,
    pub robustness: Robustness,
}

/// `summary.json`; `digest`, `steps` and `steps_per_second` are the keys scripts rely on.
#[derive(Serialize)]
pub struct Summary {
    pub scenario: String,
    pub completed: bool,
    pub error: Option<String>,
    /// Samples recorded (and digested), all steps of the run.
    pub steps: u64,
    /// The run digest (`skidsim_model::sample::RunDigest`) over every step, hex.
    pub digest: String,
    /// Steps over the time spent producing them (recording and plots excluded).
    pub steps_per_second: f64,
    pub simulation_seconds: f64,
    /// Producing and recording (the sample files, digest, statistics).
    pub loop_seconds: f64,
    /// From the start of the command to the end of the plots.
    pub wall_seconds: f64,
    /// Rows written to each sample file (every `every`-th step).
    pub rows: u64,
    pub every: u64,
    /// The sample files written (`--formats`).
    pub files: Vec<&'static str>,
    pub warnings: Vec<String>,
    /// "in-process" or "distributed".
    pub mode: &'static str,
    /// For a distributed run: its id and the messages each participant rejected.
    pub network: Option<NetworkReport>,
    #[serde(flatten)]
    pub stats: StatsSummary,
}

/// What a distributed run adds to the summary.
#[derive(Clone, Debug, serde::Serialize)]
pub struct NetworkReport {
    pub run_id: String,
    /// Messages each participant rejected (malformed, wrong version or run, duplicate, past…).
    pub rejected: std::collections::BTreeMap<String, u64>,
    /// Services restarted after they died or hung (the run went back to a checkpoint each time).
    pub restarts: u32,
    /// Services that exited with a failure after their steps were done: nothing was lost.
    pub late_exits: Vec<String>,
    /// Whether the run was secured (mutual TLS and access control): `skidsim resume` secures
    /// it again.
    pub secured: bool,
    /// Times the run stalled (no step advanced, everyone alive) and went back to a checkpoint.
    pub stalls: u64,
}

/// Fixed point where that is readable, scientific otherwise (round-off, divergence).
fn number(v: f64) -> String {
    if v == 0.0 || (1e-3..1e5).contains(&v.abs()) {
        format!("{v:.4}")
    } else {
        format!("{v:.3e}")
    }
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.error {
            None => writeln!(f, "{}: {} steps, completed", self.scenario, self.steps)?,
            Some(e) => writeln!(
                f,
                "{}: stopped after {} steps: {e}",
                self.scenario, self.steps
            )?,
        }
        writeln!(f, "digest       {}", self.digest)?;
        writeln!(
            f,
            "speed        {:.0} steps/s (simulation {:.3} s; with recording {:.3} s; \
             wall {:.3} s with plots)",
            self.steps_per_second, self.simulation_seconds, self.loop_seconds, self.wall_seconds
        )?;
        writeln!(
            f,
            "samples      {} rows (every {}) in {}",
            self.rows,
            self.every,
            self.files.join(", ")
        )?;

        writeln!(
            f,
            "\ntracking errors per segment, max |.| / RMS (m; e_theta, e_q in rad):"
        )?;
        write!(f, "{:>7} {:>9}", "segment", "from [s]")?;
        for name in ERRORS {
            write!(f, " {name:>19}")?;
        }
        writeln!(f)?;
        for s in &self.stats.segments {
            write!(f, "{:>7} {:>9.3}", s.segment, s.from)?;
            match (&s.max_abs, &s.rms) {
                (Some(max), Some(rms)) => {
                    for (m, r) in max.values.iter().zip(rms.values) {
                        write!(f, " {:>19}", format!("{} / {}", number(*m), number(r)))?;
                    }
                    writeln!(f)?;
                }
                _ => writeln!(f, "  not reached")?,
            }
        }

        if !self.stats.faults.is_empty() {
            writeln!(f, "\nfaults, max |.| of the errors while active:")?;
            write!(f, "{:>20} {:>9} {:>9}", "fault", "from [s]", "to [s]")?;
            for name in ERRORS {
                write!(f, " {name:>10}")?;
            }
            writeln!(f, " {:>8}", "lost")?;
            for fault in &self.stats.faults {
                let to = fault.to.map_or("end".to_string(), |t| format!("{t:.3}"));
                write!(f, "{:>20} {:>9.3} {to:>9}", fault.label(), fault.from)?;
                for m in fault.max_abs.values {
                    write!(f, " {:>10}", number(m))?;
                }
                let lost = fault.lost.map_or(String::new(), |n| n.to_string());
                writeln!(f, " {lost:>8}")?;
            }
        }

        write!(f, "\npeak |.| over the run:")?;
        let peak = &self.stats.peak_abs;
        for ((name, v), unit) in peak.names.iter().zip(peak.values).zip(INPUT_UNITS) {
            match v.is_nan() {
                true => write!(f, "  {name} absent")?,
                false => write!(f, "  {name} {} {unit}", number(v))?,
            }
        }
        writeln!(f)?;

        let r = &self.stats.robustness;
        writeln!(
            f,
            "\nrobustness condition k_i > sum_j Z_ij a~max_j + E_M (docs/model.md §11), \
             a~max = ({}, {}):",
            r.report.friction_error_max[0], r.report.friction_error_max[1]
        )?;
        writeln!(f, "{:>7} {:>12} {:>12}", "row", "K", "bound")?;
        for (i, row) in r.rows.iter().enumerate() {
            let mark = if r.report.rows_below.contains(&i) {
                "  below"
            } else {
                ""
            };
            writeln!(
                f,
                "{row:>7} {:>12} {:>12.3}{mark}",
                r.report.k[i], r.report.bound[i]
            )?;
        }
        if let Some(w) = &r.warning {
            writeln!(f, "{w}")?;
        }
        for w in &self.warnings {
            writeln!(f, "warning: {w}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::columns::column;

    fn paper() -> Scenario {
        skidsim_scenario::parse(include_str!("../../scenarios/paper.toml")).unwrap()
    }

    #[test]
    fn max_and_rms_are_per_segment_and_peaks_over_the_run() {
        let mut stats = Stats::new(&paper());
        let (e_x, tau2) = (column("e_x"), column("tau2"));
        for (k, (segment, ex, tau)) in [(1, 3.0, 1.0), (1, -4.0, -7.0), (2, 1.0, 2.0)]
            .into_iter()
            .enumerate()
        {
            let mut values = [0.0; N];
            values[e_x] = ex;
            values[tau2] = tau;
            stats.add(k as u64, segment, &values);
        }
        let summary = stats.finish();
        let s = &summary.segments;
        assert_eq!(s.iter().map(|g| g.samples).collect::<Vec<_>>(), [2, 1, 0]);
        assert_eq!(s[0].max_abs.unwrap().values[0], 4.0);
        assert_eq!(s[0].rms.unwrap().values[0], 12.5f64.sqrt());
        assert_eq!(s[1].rms.unwrap().values[0], 1.0);
        assert!(s[2].max_abs.is_none(), "segment 3 was not reached");
        assert_eq!(summary.peak_abs.values[4], 7.0);
    }

    #[test]
    fn a_column_a_component_leaves_absent_has_no_peak() {
        let mut stats = Stats::new(&paper());
        let (u1, u_v) = (column("u1"), column("u_v"));
        for (k, u) in [2.0, -5.0].into_iter().enumerate() {
            let mut values = [0.0; N];
            values[u1] = u;
            values[u_v] = f64::NAN;
            stats.add(k as u64, 1, &values);
        }
        let summary = stats.finish();
        assert_eq!(summary.peak_abs.values[0], 5.0);
        assert!(summary.peak_abs.values[2].is_nan());
        let json = serde_json::to_value(summary.peak_abs).unwrap();
        assert_eq!(json["u_v"], serde_json::Value::Null);
    }

    #[test]
    fn fault_intervals_come_from_the_flags_with_their_errors_and_losses() {
        let mut stats = Stats::new(&paper());
        let e_y = column("e_y");
        let loss = flags::STATE_LOSS;
        // Step: flags, e_y. A state loss over steps 2..5 (lost at 3), a left drive loss from 4
        // to the end.
        let steps = [
            (0, 0.5),
            (0, 9.0),
            (loss, 1.0),
            (loss | flags::STATE_LOST, -2.0),
            (loss | flags::DRIVE_LOSS_LEFT, 0.5),
            (flags::DRIVE_LOSS_LEFT, 3.0),
        ];
        for (k, (set, ey)) in steps.into_iter().enumerate() {
            let mut values = [0.0; N];
            values[T] = k as f64 * 0.5;
            values[FAULTS] = f64::from(set);
            values[e_y] = ey;
            stats.add(k as u64, 1, &values);
        }
        let faults = stats.finish().faults;
        let got: Vec<_> = faults
            .iter()
            .map(|f| {
                (
                    f.label(),
                    f.from_step,
                    f.to_step,
                    f.samples,
                    f.max_abs.values[1],
                    f.lost,
                )
            })
            .collect();
        assert_eq!(
            got,
            [
                ("link-loss state".to_string(), 2, Some(5), 3, 2.0, Some(1)),
                ("drive-loss left".to_string(), 4, None, 2, 3.0, None),
            ]
        );
        assert_eq!((faults[0].from, faults[0].to), (1.0, Some(2.5)));
    }

    #[test]
    fn the_warning_names_the_rows_below_the_bound_and_the_part_affected() {
        let mut scenario = paper();
        let warning = robustness_warning(&RobustnessReport::of(&scenario)).unwrap();
        assert!(
            warning.contains("eta1") && warning.contains("eta3"),
            "{warning}"
        );
        assert!(warning.contains("the platform is not expected to converge"));
        scenario.gains.k = [2000.0, 2000.0, 2000.0, 10.0, 10.0];
        assert_eq!(robustness_warning(&RobustnessReport::of(&scenario)), None);
    }
}
