"""A reference of one's own: a figure-eight (a lemniscate of Gerono) from the scenario's start,
x = x0 + A sin ωt, y = y0 + (A/2) sin 2ωt, with its derivatives in closed form
(docs/components.md).

    skidsim run scenarios/paper.toml --trajectory clients/python/examples/figure_eight.py:FigureEight

The heading, speed, turn rate and their derivatives come from the path's first three
derivatives as the trajectory service computes them (``skidsim.trajectory.from_path``); the arm
is held at the scenario's ``arm_reference``. At t = 0 the path starts at (x0, y0) heading 45°
at A ω √2 m/s.
"""

from __future__ import annotations

import math

import skidsim
from skidsim.trajectory import from_path


class FigureEight(skidsim.Trajectory):
    #: The size [m], the rate [rad/s] (one loop of the eight in 2π/ω s) and the start [m].
    amplitude = 5.0
    rate = 0.1
    start = (-10.0, -10.0)

    def step(self, k):
        A, w = self.amplitude, self.rate
        phase = w * k * self.scenario.dt
        s1, c1 = math.sin(phase), math.cos(phase)
        s2, c2 = math.sin(2.0 * phase), math.cos(2.0 * phase)
        p = (self.start[0] + A * s1, self.start[1] + 0.5 * A * s2)
        v = (A * w * c1, A * w * c2)
        a = (-A * w * w * s1, -2.0 * A * w * w * s2)
        j = (-A * w ** 3 * c1, -4.0 * A * w ** 3 * c2)
        return from_path(1, p, v, a, j, self.scenario.arm_reference)
