//! PNG plots in the manner of the paper's figures 3–6: the path against the desired path, the
//! platform and arm errors (with the intervals of the run's faults shaded), the inputs.
//!
//! The samples are decimated while they stream: each bucket of `stride` steps keeps its first
//! sample (for the x–y path) and, per column, its minimum and maximum with their times, so that
//! chattering torques keep their envelope however long the run is.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};
use skidsim_model::sample::Sample;
use skidsim_model::scenario::Scenario;

use crate::columns::column;
use crate::summary::FaultSummary;

const N: usize = Sample::COLUMNS.len();
/// At most this many buckets, so about twice as many points per series.
const MAX_BUCKETS: u64 = 2500;
const T: usize = column("t");

/// The columns the plots draw against t ([`FIGURES`]) and against each other ([`PATH_LINES`]):
/// the only ones a bucket keeps, so that it is a few hundred bytes, which a run's recorder state
/// saves at every kept checkpoint ([`crate::recorder_state`]).
const ENVELOPES: [usize; 10] = crate::columns::columns([
    "e_x", "e_y", "e_theta", "e_q1", "e_q2", "u1", "u2", "u_v", "tau1", "tau2",
]);
const CURVES: [usize; 4] = crate::columns::columns(["x_d", "y_d", "x", "y"]);

/// Where column `c` is kept in a bucket's arrays of `kept`.
const fn slot<const K: usize>(kept: &[usize; K], c: usize) -> usize {
    let mut i = 0;
    while i < K {
        if kept[i] == c {
            return i;
        }
        i += 1;
    }
    panic!("a column the plots draw is not kept in their buckets");
}

// Every column the plots draw is kept: checked when this compiles.
const _: () = {
    let mut f = 0;
    while f < FIGURES.len() {
        let panels = FIGURES[f].1;
        let mut p = 0;
        while p < panels.len() {
            let mut l = 0;
            while l < panels[p].lines.len() {
                slot(&ENVELOPES, panels[p].lines[l].0);
                l += 1;
            }
            p += 1;
        }
        f += 1;
    }
    let mut i = 0;
    while i < PATH_LINES.len() {
        slot(&CURVES, PATH_LINES[i].0 .0);
        slot(&CURVES, PATH_LINES[i].0 .1);
        i += 1;
    }
};

const E: usize = ENVELOPES.len();

/// A stretch of `stride` steps: the first sample of the [`CURVES`], and the minimum and the
/// maximum of each of the [`ENVELOPES`] with their times.
#[derive(Clone, Copy, bincode::Encode, bincode::Decode)]
struct Bucket {
    first: [f64; CURVES.len()],
    min: [f64; E],
    t_min: [f64; E],
    max: [f64; E],
    t_max: [f64; E],
    samples: u64,
}

impl Bucket {
    fn start(values: &[f64; N]) -> Bucket {
        let t = [values[T]; E];
        let envelopes = ENVELOPES.map(|c| values[c]);
        Bucket {
            first: CURVES.map(|c| values[c]),
            min: envelopes,
            t_min: t,
            max: envelopes,
            t_max: t,
            samples: 1,
        }
    }

    fn extend(&mut self, values: &[f64; N]) {
        let t = values[T];
        for (i, &c) in ENVELOPES.iter().enumerate() {
            let v = values[c];
            if v < self.min[i] {
                self.min[i] = v;
                self.t_min[i] = t;
            }
            if v > self.max[i] {
                self.max[i] = v;
                self.t_max[i] = t;
            }
        }
        self.samples += 1;
    }
}

/// The decimated record of a run, built one sample at a time.
pub struct PlotBuffer {
    stride: u64,
    state: PlotState,
}

/// What a [`PlotBuffer`] holds of the samples so far, saved with a kept checkpoint so that a
/// fork from there goes on decimating (its stride is the scenario's).
#[derive(Clone, bincode::Encode, bincode::Decode)]
pub struct PlotState {
    buckets: Vec<Bucket>,
    current: Option<Bucket>,
    last: Option<[f64; N]>,
}

impl PlotBuffer {
    /// `expected_steps` sets the stride; a longer stream only makes more points.
    pub fn new(expected_steps: u64) -> PlotBuffer {
        let stride = expected_steps.div_ceil(MAX_BUCKETS).max(1);
        PlotBuffer {
            stride,
            state: PlotState {
                buckets: Vec::with_capacity(expected_steps.div_ceil(stride) as usize),
                current: None,
                last: None,
            },
        }
    }

    pub fn state(&self) -> &PlotState {
        &self.state
    }

    /// The buffer of a run of `expected_steps` that goes on from `state`, the buffer of `samples`
    /// samples; an error if it is not.
    pub fn resume(
        expected_steps: u64,
        samples: u64,
        state: PlotState,
    ) -> Result<PlotBuffer, String> {
        let mut buffer = PlotBuffer::new(expected_steps);
        let held = state.buckets.len() as u64 * buffer.stride
            + state.current.as_ref().map_or(0, |b| b.samples);
        if held != samples || state.buckets.iter().any(|b| b.samples != buffer.stride) {
            return Err(format!(
                "its plot buffer holds {held} samples in buckets of {} where {samples} in buckets \
                 of {} were expected",
                state.buckets.first().map_or(0, |b| b.samples),
                buffer.stride
            ));
        }
        buffer.state.buckets.extend(state.buckets);
        buffer.state.current = state.current;
        buffer.state.last = state.last;
        Ok(buffer)
    }

    pub fn add(&mut self, values: &[f64; N]) {
        let state = &mut self.state;
        let full = match &mut state.current {
            Some(bucket) => {
                bucket.extend(values);
                bucket.samples == self.stride
            }
            None => {
                state.current = Some(Bucket::start(values));
                self.stride == 1
            }
        };
        if full {
            state.buckets.extend(state.current.take());
        }
        state.last = Some(*values);
    }

    pub fn finish(self) -> Traces {
        let mut state = self.state;
        state.buckets.extend(state.current);
        Traces {
            buckets: state.buckets,
            last: state.last,
        }
    }
}

/// The decimated samples, ready to draw.
pub struct Traces {
    buckets: Vec<Bucket>,
    last: Option<[f64; N]>,
}

impl Traces {
    /// Column `c` against t: each bucket's extremes, in time order.
    fn envelope(&self, column: usize) -> Vec<(f64, f64)> {
        let c = slot(&ENVELOPES, column);
        let mut points = Vec::with_capacity(2 * self.buckets.len());
        // A column a Python component leaves absent (NaN, docs/components.md) draws no line.
        for b in self.buckets.iter().filter(|b| !b.min[c].is_nan()) {
            let (lo, hi) = ((b.t_min[c], b.min[c]), (b.t_max[c], b.max[c]));
            match lo.0.partial_cmp(&hi.0) {
                Some(std::cmp::Ordering::Less) => points.extend([lo, hi]),
                Some(std::cmp::Ordering::Greater) => points.extend([hi, lo]),
                _ => points.push(lo),
            }
        }
        points
    }

    /// Column `cy` against column `cx`: the first sample of each bucket and the last sample.
    fn curve(&self, cx: usize, cy: usize) -> Vec<(f64, f64)> {
        let (sx, sy) = (slot(&CURVES, cx), slot(&CURVES, cy));
        let firsts = self.buckets.iter().map(|b| (b.first[sx], b.first[sy]));
        firsts
            .chain(self.last.as_ref().map(|v| (v[cx], v[cy])))
            .collect()
    }

    fn t_end(&self) -> f64 {
        self.last.map_or(0.0, |v| v[T])
    }
}

/// Lines of one chart, as (column, legend label).
type Lines = &'static [(usize, &'static str)];

struct Panel {
    heading: &'static str,
    y_desc: &'static str,
    lines: Lines,
    /// Whether the fault intervals are shaded: on the errors, which is where a fault shows.
    faults: bool,
}

/// The time plots, by file: one panel per chart, stacked.
const FIGURES: [(&str, &[Panel]); 3] = [
    (
        "platform_errors.png",
        &[Panel {
            heading: "platform tracking errors",
            y_desc: "e_x, e_y [m];  e_θ [rad]",
            lines: &[
                (column("e_x"), "e_x [m]"),
                (column("e_y"), "e_y [m]"),
                (column("e_theta"), "e_θ [rad]"),
            ],
            faults: true,
        }],
    ),
    (
        "arm_errors.png",
        &[Panel {
            heading: "arm tracking errors",
            y_desc: "e_q [rad]",
            lines: &[
                (column("e_q1"), "e_q1 [rad]"),
                (column("e_q2"), "e_q2 [rad]"),
            ],
            faults: true,
        }],
    ),
    (
        "torques.png",
        &[
            Panel {
                heading: "platform inputs",
                y_desc: "u1, u2 [N m];  u_v [N]",
                lines: &[
                    (column("u1"), "u1 [N m]"),
                    (column("u2"), "u2 [N m]"),
                    (column("u_v"), "u_v [N] (virtual, zero)"),
                ],
                faults: false,
            },
            Panel {
                heading: "arm joint torques",
                y_desc: "τ [N m]",
                lines: &[(column("tau1"), "τ1 [N m]"), (column("tau2"), "τ2 [N m]")],
                faults: false,
            },
        ],
    ),
];

const PATH_LINES: [((usize, usize), &str); 2] = [
    ((column("x_d"), column("y_d")), "desired path (x_d, y_d)"),
    ((column("x"), column("y")), "platform (x, y)"),
];

const COLORS: [RGBColor; 3] = [RGBColor(31, 119, 180), RGBColor(214, 39, 40), BLACK];
const SWITCH: RGBColor = RGBColor(150, 150, 150);
/// Fault shading, one colour per fault (kind and target), drawn translucent.
const FAULT_COLORS: [RGBColor; 12] = [
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(188, 189, 34),
    RGBColor(127, 127, 127),
    RGBColor(255, 187, 120),
    RGBColor(152, 223, 138),
    RGBColor(197, 176, 213),
    RGBColor(158, 218, 229),
];
const FONT: &str = "sans-serif";
const MARGIN: u32 = 12;
const X_LABELS: u32 = 45;
const Y_LABELS: u32 = 80;

/// Writes path.png and the time plots into `dir`, the `faults` shaded on the error plots;
/// returns a warning when there is no font, in which case the plots are drawn without text.
pub fn render(
    dir: &Path,
    scenario: &Scenario,
    traces: Traces,
    faults: &[FaultSummary],
) -> anyhow::Result<Option<String>> {
    let font = font();
    let text = font.is_ok();
    // Segments may start after the run's end (or after a divergence): only those inside show.
    let switches: Vec<f64> = scenario
        .segments
        .iter()
        .skip(1)
        .map(|s| s.from_time)
        .filter(|&t| t < traces.t_end())
        .collect();
    // One colour per distinct fault (kind and target), in order of first appearance; the legend
    // names each once.
    let mut names: Vec<String> = Vec::new();
    let mut shades = Vec::with_capacity(faults.len());
    for f in faults {
        let name = f.label();
        let first = !names.contains(&name);
        if first {
            names.push(name.clone());
        }
        let index = names.iter().position(|n| *n == name).unwrap_or(0);
        shades.push(Shade {
            from: f.from,
            to: f.to.unwrap_or(traces.t_end()),
            color: FAULT_COLORS[index % FAULT_COLORS.len()],
            legend: first.then_some(name),
        });
    }

    let path_file = dir.join("path.png");
    let root = BitMapBackend::new(&path_file, (900, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let lines: Vec<(Vec<(f64, f64)>, &str)> = PATH_LINES
        .iter()
        .map(|&((cx, cy), label)| (traces.curve(cx, cy), label))
        .collect();
    let title = format!("{}: platform path", scenario.name);
    chart(&root, &title, "x [m]", "y [m]", &lines, None, text)?;
    root.present()?;

    for (file, panels) in FIGURES {
        let file: PathBuf = dir.join(file);
        let root = BitMapBackend::new(&file, (1200, 450 * panels.len() as u32)).into_drawing_area();
        root.fill(&WHITE)?;
        for (area, panel) in root.split_evenly((panels.len(), 1)).iter().zip(panels) {
            let lines: Vec<(Vec<(f64, f64)>, &str)> = panel
                .lines
                .iter()
                .map(|&(c, label)| (traces.envelope(c), label))
                .collect();
            let title = format!("{}: {}", scenario.name, panel.heading);
            let time = TimeAxis {
                end: traces.t_end(),
                switches: &switches,
                shades: if panel.faults { &shades } else { &[] },
            };
            chart(
                area,
                &title,
                "t [s]",
                panel.y_desc,
                &lines,
                Some(time),
                text,
            )?;
        }
        root.present()?;
    }
    Ok(font.err())
}

/// A time x axis: its end, the segment switches (marked by dashed lines) and the intervals to
/// shade.
struct TimeAxis<'a> {
    end: f64,
    switches: &'a [f64],
    shades: &'a [Shade],
}

/// A shaded time interval [from, to] and, for the first of its kind, its legend entry.
struct Shade {
    from: f64,
    to: f64,
    color: RGBColor,
    legend: Option<String>,
}

/// One chart; without a time axis it is an x–y chart with equal scales.
fn chart(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    lines: &[(Vec<(f64, f64)>, &str)],
    time: Option<TimeAxis<'_>>,
    text: bool,
) -> anyhow::Result<()> {
    let area = if text {
        area.titled(title, (FONT, 22))?
    } else {
        area.clone()
    };
    let points = || lines.iter().flat_map(|(p, _)| p.iter());
    let mut y = span(points().map(|p| p.1));
    let x = match &time {
        Some(axis) => (0.0, axis.end.max(f64::MIN_POSITIVE)),
        None => {
            let mut x = span(points().map(|p| p.0));
            let (w, h) = area.dim_in_pixel();
            let labels = if text { (Y_LABELS, X_LABELS) } else { (0, 0) };
            let pixels = (
                w.saturating_sub(2 * MARGIN + labels.0).max(1) as f64,
                h.saturating_sub(2 * MARGIN + labels.1).max(1) as f64,
            );
            equal_scales(&mut x, &mut y, pixels);
            x
        }
    };

    let mut builder = ChartBuilder::on(&area);
    builder.margin(MARGIN);
    if text {
        builder
            .x_label_area_size(X_LABELS)
            .y_label_area_size(Y_LABELS);
    }
    let mut chart = builder.build_cartesian_2d(x.0..x.1, y.0..y.1)?;
    let mut mesh = chart.configure_mesh();
    mesh.light_line_style(WHITE);
    if text {
        mesh.x_desc(x_desc).y_desc(y_desc).label_style((FONT, 14));
    }
    mesh.draw()?;

    for shade in time.iter().flat_map(|axis| axis.shades) {
        let series = chart.draw_series([Rectangle::new(
            [(shade.from, y.0), (shade.to, y.1)],
            shade.color.mix(0.18).filled(),
        )])?;
        if let (true, Some(name)) = (text, &shade.legend) {
            let color = shade.color;
            series
                .label(format!("fault: {name}"))
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 20, y + 5)], color.mix(0.4).filled())
                });
        }
    }
    for &t in time.iter().flat_map(|axis| axis.switches) {
        chart.draw_series(DashedLineSeries::new(
            [(t, y.0), (t, y.1)],
            6,
            4,
            SWITCH.stroke_width(1),
        ))?;
    }
    for ((points, label), &color) in lines.iter().zip(COLORS.iter().cycle()) {
        let series = chart.draw_series(LineSeries::new(
            points.iter().copied(),
            color.stroke_width(1),
        ))?;
        if text {
            series
                .label(*label)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color));
        }
    }
    if text {
        chart
            .configure_series_labels()
            .label_font((FONT, 14))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
    }
    Ok(())
}

/// The range of the finite values, padded by 5 %, never empty.
fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return (-1.0, 1.0);
    }
    let pad = if hi > lo {
        0.05 * (hi - lo)
    } else {
        (0.1 * lo.abs()).max(1e-12)
    };
    (lo - pad, hi + pad)
}

/// Widens the narrower range so one metre is as long on both axes (pixels = plotting area).
fn equal_scales(x: &mut (f64, f64), y: &mut (f64, f64), pixels: (f64, f64)) {
    let per_pixel = ((x.1 - x.0) / pixels.0).max((y.1 - y.0) / pixels.1);
    for (r, p) in [(x, pixels.0), (y, pixels.1)] {
        let (mid, half) = (0.5 * (r.0 + r.1), 0.5 * per_pixel * p);
        *r = (mid - half, mid + half);
    }
}

/// Registers a sans-serif font once per process: plotters' ab_glyph text needs 'static bytes.
/// Err says why the plots have no text.
fn font() -> Result<(), String> {
    static FONT_LOADED: OnceLock<Result<(), String>> = OnceLock::new();
    FONT_LOADED.get_or_init(load_font).clone()
}

const FONT_PATHS: [&str; 5] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// $SKIDSIM_FONT if set, else the first of the common paths that holds a usable font.
fn load_font() -> Result<(), String> {
    let chosen = std::env::var_os("SKIDSIM_FONT").filter(|v| !v.is_empty());
    let candidates: Vec<PathBuf> = match &chosen {
        Some(path) => vec![PathBuf::from(path)],
        None => FONT_PATHS.iter().map(PathBuf::from).collect(),
    };
    let mut tried = Vec::new();
    for path in &candidates {
        match std::fs::read(path) {
            Ok(bytes) => {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                match register_font(FONT, FontStyle::Normal, bytes) {
                    Ok(()) => return Ok(()),
                    Err(_) => tried.push(format!("{} (not a usable font)", path.display())),
                }
            }
            Err(e) => tried.push(format!("{} ({e})", path.display())),
        }
    }
    Err(format!(
        "no font for the plot text, so the plots have none; tried {}; set SKIDSIM_FONT to a \
         TrueType (.ttf) file or install the Debian package fonts-dejavu-core",
        tried.join(", ")
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    const U1: usize = column("u1");
    const X: usize = column("x");
    const Y: usize = column("y");

    /// A sample at step k with u1, and the path (x, y) at (t, u1).
    fn sample(k: u64, u1: f64) -> [f64; N] {
        let mut values = [0.0; N];
        values[T] = k as f64 * 1e-3;
        values[U1] = u1;
        values[X] = values[T];
        values[Y] = u1;
        values
    }

    #[test]
    fn a_one_step_spike_survives_decimation_and_points_stay_bounded() {
        let steps = 100_000;
        let mut buffer = PlotBuffer::new(steps);
        for k in 0..steps {
            let u1 = match k {
                12_345 => 500.0,
                67_890 => -300.0,
                _ => (k as f64 * 0.01).sin(),
            };
            buffer.add(&sample(k, u1));
        }
        let traces = buffer.finish();
        let points = traces.envelope(U1);
        assert!(points.len() <= 2 * MAX_BUCKETS as usize);
        assert!(points.contains(&(12.345, 500.0)));
        assert!(points.contains(&(67.89, -300.0)));
        assert!(points.windows(2).all(|w| w[0].0 < w[1].0), "time order");
        assert_eq!(traces.t_end(), (steps - 1) as f64 * 1e-3);
    }

    #[test]
    fn the_curve_ends_at_the_last_sample_of_a_partial_bucket() {
        let mut buffer = PlotBuffer::new(10_000);
        for k in 0..10_001 {
            buffer.add(&sample(k, k as f64));
        }
        let curve = buffer.finish().curve(X, Y);
        assert_eq!(curve.first(), Some(&(0.0, 0.0)));
        assert_eq!(curve.last(), Some(&(10.0, 10_000.0)));
    }

    #[test]
    fn equal_scales_give_one_length_per_pixel_on_both_axes() {
        let (mut x, mut y) = ((0.0, 10.0), (-1.0, 1.0));
        equal_scales(&mut x, &mut y, (800.0, 400.0));
        assert_eq!(x, (0.0, 10.0));
        assert!(((y.1 - y.0) / 400.0 - 10.0 / 800.0).abs() < 1e-12);
        assert_eq!(0.5 * (y.0 + y.1), 0.0);
    }
}
