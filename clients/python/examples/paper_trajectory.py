"""The paper's trajectory written in Python (docs/components.md, docs/model.md §7): the
scenario's segments, lines and arcs, each starting where the previous one ends unless it gives
its start, and the reference's heading, speed, turn rate and their derivatives from the path's
first three derivatives.

    skidsim run scenarios/paper.toml --trajectory clients/python/examples/paper_trajectory.py:PaperTrajectory

It gives the trajectory service's run bit for bit (same digest): every expression in the order
of ``skidsim_model::trajectory``, with atan2, sin, cos and the arc's radius from
``skidsim.trig`` (the model's own functions; Python's ``math`` may differ in the last bit), and
the reference from the path's derivatives by ``skidsim.trajectory.from_path``.
"""

from __future__ import annotations

import bisect

import skidsim
from skidsim.trajectory import from_path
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
        return from_path(index + 1, p, v, a, j, self.scenario.arm_reference)
