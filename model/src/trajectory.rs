//! The desired trajectory (docs/model.md §7): a path of line and circular-arc pieces joined
//! continuously in position, switched by the integer step, and a constant arm reference.

use serde::{Deserialize, Serialize};

use crate::core::Core;
use crate::events::Event;
use crate::trig::{atan2, sin_cos};

/// One reference sample at step k: the platform path with three derivatives, the quantities the
/// kinematic controller uses, and the arm reference.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    /// Active path segment, counted from 1.
    pub segment: u32,
    pub x_d: f64,
    pub y_d: f64,
    pub xdot_d: f64,
    pub ydot_d: f64,
    pub xddot_d: f64,
    pub yddot_d: f64,
    pub xdddot_d: f64,
    pub ydddot_d: f64,
    /// atan2(ẏ_d, ẋ_d) [rad].
    pub theta_d: f64,
    pub v_d: f64,
    pub omega_d: f64,
    pub vdot_d: f64,
    pub omegadot_d: f64,
    pub q_rd: [f64; 2],
    pub qdot_rd: [f64; 2],
    pub qddot_rd: [f64; 2],
}

/// The shape of one piece of path, from its start point.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Piece {
    /// p(τ) = p0 + v τ.
    Line { velocity: [f64; 2] },
    /// p(τ) = c + R (cos(φ0 + ω τ), sin(φ0 + ω τ)), with R and φ0 from the start point p0;
    /// ω > 0 turns counter-clockwise.
    Arc { center: [f64; 2], rate: f64 },
}

/// A piece of path and when it starts.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SegmentSpec {
    /// The first step of the segment, round(T_i / Δt).
    pub from_step: u64,
    /// T_i [s]; τ = t − T_i inside the segment.
    pub from_time: f64,
    /// Where it starts; `None` continues from where the previous segment is at T_i.
    pub start: Option<[f64; 2]>,
    pub piece: Piece,
}

/// A segment with its start point resolved.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Segment {
    from_step: u64,
    from_time: f64,
    start: [f64; 2],
    piece: Piece,
}

/// Position and its first three derivatives.
type Jet = [[f64; 2]; 4];

impl Segment {
    fn jet(&self, t: f64) -> Jet {
        let tau = t - self.from_time;
        let p0 = self.start;
        match self.piece {
            Piece::Line { velocity: v } => [
                [p0[0] + v[0] * tau, p0[1] + v[1] * tau],
                v,
                [0.0; 2],
                [0.0; 2],
            ],
            Piece::Arc { center: c, rate: w } => {
                let (dx, dy) = (p0[0] - c[0], p0[1] - c[1]);
                let radius = dx.hypot(dy);
                let phi = atan2(dy, dx) + w * tau;
                let (s, co) = sin_cos(phi);
                let rw = radius * w;
                [
                    [c[0] + radius * co, c[1] + radius * s],
                    [-rw * s, rw * co],
                    [-rw * w * co, -rw * w * s],
                    [rw * w * w * s, -rw * w * w * co],
                ]
            }
        }
    }
}

/// The platform path: segments in order of their start step, the first at step 0.
#[derive(Clone, Debug, PartialEq)]
pub struct Path {
    segments: Vec<Segment>,
}

impl Path {
    /// Resolves the start points. The specs must be validated already: the first starts at step 0
    /// and has a start point, steps increase, lines move and arcs turn.
    pub fn new(specs: &[SegmentSpec]) -> Self {
        let mut segments: Vec<Segment> = Vec::with_capacity(specs.len());
        for spec in specs {
            let start = match (spec.start, segments.last()) {
                (Some(p), _) => p,
                (None, Some(prev)) => prev.jet(spec.from_time)[0],
                (None, None) => [0.0, 0.0],
            };
            segments.push(Segment {
                from_step: spec.from_step,
                from_time: spec.from_time,
                start,
                piece: spec.piece,
            });
        }
        Path { segments }
    }

    /// The segment index (from 0) active at step k.
    fn index_at(&self, k: u64) -> usize {
        self.segments
            .partition_point(|s| s.from_step <= k)
            .saturating_sub(1)
    }
}

/// The trajectory core: stateless, the reference at step k is a function of k.
#[derive(Clone, Debug)]
pub struct Trajectory {
    path: Path,
    arm: [f64; 2],
    dt: f64,
}

impl Trajectory {
    pub fn new(path: Path, arm: [f64; 2], dt: f64) -> Self {
        Trajectory { path, arm, dt }
    }

    /// The reference at step k, t_k = k Δt.
    pub fn reference(&self, k: u64) -> Reference {
        let t = k as f64 * self.dt;
        let index = self.path.index_at(k);
        let [p, v, a, j] = self.path.segments[index].jet(t);
        let speed_sq = v[0] * v[0] + v[1] * v[1];
        let v_d = speed_sq.sqrt();
        let omega_d = (v[0] * a[1] - v[1] * a[0]) / speed_sq;
        let vdot_d = (v[0] * a[0] + v[1] * a[1]) / v_d;
        Reference {
            segment: index as u32 + 1,
            x_d: p[0],
            y_d: p[1],
            xdot_d: v[0],
            ydot_d: v[1],
            xddot_d: a[0],
            yddot_d: a[1],
            xdddot_d: j[0],
            ydddot_d: j[1],
            theta_d: atan2(v[1], v[0]),
            v_d,
            omega_d,
            vdot_d,
            omegadot_d: (v[0] * j[1] - v[1] * j[0]) / speed_sq - 2.0 * omega_d * vdot_d / v_d,
            q_rd: self.arm,
            qdot_rd: [0.0; 2],
            qddot_rd: [0.0; 2],
        }
    }

    /// The first step of every segment.
    pub fn segment_starts(&self) -> Vec<u64> {
        self.path.segments.iter().map(|s| s.from_step).collect()
    }
}

impl Core for Trajectory {
    type Input = ();
    type Output = Reference;
    type Snapshot = ();

    fn step(&mut self, k: u64, _: &()) -> Reference {
        self.reference(k)
    }

    fn apply(&mut self, _: &Event) {}

    fn snapshot(&self) {}

    fn restore(&mut self, _: &()) {}
}
