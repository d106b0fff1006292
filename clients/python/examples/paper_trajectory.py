"""The paper's trajectory written in Python (docs/components.md, docs/model.md §7): the
scenario's segments, lines and arcs, each starting where the previous one ends unless it gives
its start, and the reference's heading, speed, turn rate and their derivatives from the path's
first three derivatives.

    skidsim run scenarios/paper.toml --trajectory clients/python/examples/paper_trajectory.py:PaperTrajectory

It gives the trajectory service's run bit for bit (same digest): every expression in the order
of ``skidsim_model::trajectory``, with atan2, sin, cos and the arc's radius from
``skidsim.trig`` (the model's own functions; Python's ``math`` may differ in the last bit).
"""

from __future__ import annotations

import bisect
import math

import skidsim
from skidsim.trig import atan2, hypot, sin_cos


class _Segment:
    """A piece of the path from its first step on: its position and first three derivatives
    (the jet) at a time."""

    def __init__(self, spec, start):
        self.from_step, self.from_time = spec["from_step"], spec["from_time"]
        self.start = start
        self.kind = spec["kind"]
        if self.kind == "line":
            self.velocity = spec["velocity"]
        else:
            self.center, self.rate = spec["center"], spec["rate"]

    def jet(self, t):
        tau = t - self.from_time
        p0 = self.start
        if self.kind == "line":
            v = self.velocity
            return ((p0[0] + v[0] * tau, p0[1] + v[1] * tau), v, (0.0, 0.0), (0.0, 0.0))
        c, w = self.center, self.rate
        dx, dy = p0[0] - c[0], p0[1] - c[1]
        radius = hypot(dx, dy)
        s, co = sin_cos(atan2(dy, dx) + w * tau)
        rw = radius * w
        return ((c[0] + radius * co, c[1] + radius * s),
                (-rw * s, rw * co),
                (-rw * w * co, -rw * w * s),
                (rw * w * w * s, -rw * w * w * co))


class PaperTrajectory(skidsim.Trajectory):
    def __init__(self, scenario):
        super().__init__(scenario)
        self.segments = []
        for spec in scenario.segments:
            start = spec["start"]
            if start is None:
                start = self.segments[-1].jet(spec["from_time"])[0] if self.segments \
                    else (0.0, 0.0)
            self.segments.append(_Segment(spec, start))
        self.starts = [s.from_step for s in self.segments]

    def step(self, k):
        index = max(bisect.bisect_right(self.starts, k) - 1, 0)
        p, v, a, j = self.segments[index].jet(k * self.scenario.dt)
        speed_sq = v[0] * v[0] + v[1] * v[1]
        v_d = math.sqrt(speed_sq)
        omega_d = (v[0] * a[1] - v[1] * a[0]) / speed_sq
        vdot_d = (v[0] * a[0] + v[1] * a[1]) / v_d
        return skidsim.wire.Reference(
            segment=index + 1,
            x_d=p[0], y_d=p[1], xdot_d=v[0], ydot_d=v[1], xddot_d=a[0], yddot_d=a[1],
            xdddot_d=j[0], ydddot_d=j[1],
            theta_d=atan2(v[1], v[0]),
            v_d=v_d, omega_d=omega_d, vdot_d=vdot_d,
            omegadot_d=(v[0] * j[1] - v[1] * j[0]) / speed_sq - 2.0 * omega_d * vdot_d / v_d,
            q_rd=tuple(self.scenario.arm_reference), qdot_rd=(0.0, 0.0), qddot_rd=(0.0, 0.0),
        )
