"""A plain law of one's own: PD on the platform's tracking errors, PD with gravity compensation
on the arm, no model of the dynamics and no friction estimate (docs/components.md).

    skidsim run scenarios/paper-disturbed.toml --controller clients/python/examples/pd_controller.py:PlatformPd

The platform's errors are those the recorder records (``skidsim.controller.tracking_errors``:
e_x along the platform, e_y across it, e_θ): a forward force F from e_x and the speed error, a
yaw moment M from e_θ, e_y and the turn-rate error, shared out over the two sides as the
platform's input map has it (docs/model.md §4: u1 = r (F + M/c) / 2, u2 = r (F − M/c) / 2).
"""

from __future__ import annotations

import math

import skidsim
from skidsim.controller import tracking_errors


class PlatformPd(skidsim.Controller):
    """Gains per unit error: F [N per m, N per m/s], M [N m per rad, N m per m, N m per rad/s],
    the joints [N m per rad, N m per rad/s]."""

    kp_x, kd_x = 800.0, 600.0
    kp_theta, kp_y, kd_theta = 3000.0, 1500.0, 600.0
    kp_q, kd_q = 400.0, 60.0

    def __init__(self, scenario):
        super().__init__(scenario)
        self.k = scenario.constants

    def step(self, k, measured, r):
        K = self.k
        e_x, e_y, e_theta, e_q1, e_q2 = tracking_errors(measured, r)
        zeta = measured.zeta
        v, omega = zeta[0] + zeta[1], (zeta[0] - zeta[1]) / K.c
        force = -self.kp_x * e_x + self.kd_x * (r.v_d * math.cos(e_theta) - v)
        moment = (-self.kp_theta * e_theta - self.kp_y * e_y
                  + self.kd_theta * (r.omega_d - omega))
        u1 = K.r * (force + moment / K.c) / 2.0
        u2 = K.r * (force - moment / K.c) / 2.0
        gravity = K.m2 * K.g * K.ell * math.cos(measured.q[6])
        tau1 = -self.kp_q * e_q1 - self.kd_q * (zeta[3] - r.qdot_rd[0])
        tau2 = -self.kp_q * e_q2 - self.kd_q * (zeta[4] - r.qdot_rd[1]) + gravity
        return u1, u2, tau1, tau2
