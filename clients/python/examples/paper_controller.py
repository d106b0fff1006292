"""The paper's controller as a Python component (docs/model.md §8; the Rust reference is
model/src/controller.rs): Samson's kinematic law for the platform, the arm's references and the
sliding-mode dynamic law with the virtual force held at zero by integrating η3r.

    skidsim run scenarios/paper.toml --controller clients/python/examples/paper_controller.py:PaperController

It gives the Rust controller's bits: every expression is evaluated in the order the Rust one is
(the matrix-vector products summed column by column, as nalgebra does), and sin, cos and tanh
are the model's own (``skidsim.trig``, the pure-Rust libm) rather than Python's ``math`` or
numpy's, which may differ in the last bit. The matrices are tuples of Python floats: for 5×5,
numpy's arrays cost more per step than the arithmetic, and ``numpy.dot`` sums in another order.
"""

from __future__ import annotations

import math

import skidsim
from skidsim.trig import sin_cos, tanh


def sinc_and_derivative(e, s, c):
    """sin(e)/e and its derivative, from s = sin e and c = cos e, as a series below 1e-4."""
    if abs(e) < 1e-4:
        return 1.0 - e * e / 6.0, -e / 3.0 + e * e * e / 30.0
    return s / e, (e * c - s) / (e * e)


def sgn(v):
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


def wrap_angle(e):
    """e wrapped into (−π, π]."""
    r = math.fmod(math.pi - e, 2.0 * math.pi)
    return math.pi - (r + 2.0 * math.pi if r < 0.0 else r)


def mstar(k, s1, c1, s2, c2):
    """M*(q1, q2) in closed form (docs/model.md §6; tools/derive_reduced.py)."""
    m_b, I_b, I_k, J1, m2, ell, I_r, c, r = (k.m_b, k.i_b, k.i_k, k.j1, k.m2, k.ell, k.i_r,
                                             k.c, k.r)
    t0 = 1.0 / c
    t1 = ell * m2
    t2 = s1 * t1
    t3 = c2 * t2
    t4 = 2.0 * t0 * t3
    t5 = c * c
    t6 = 1.0 / t5
    t7 = c2 * c2
    t8 = I_r * t7
    t9 = ell * ell * m2
    t10 = t7 * t9
    t11 = m2 + m_b
    t12 = I_b * t6 + 8.0 * I_k / (r * r) + J1 * t6 + t10 * t6 + t11 + t6 * t8
    t13 = J1 + t10 + t8
    t14 = t6 * (-I_b + m2 * t5 + m_b * t5 - t13)
    t15 = c1 * t1
    t16 = c2 * t15
    t17 = t0 * t16
    t18 = c * t3
    t19 = t0 * (t13 - t18)
    t20 = -s2 * t15
    t21 = -t17
    t22 = -t0 * (t13 + t18)
    t23 = -s2 * t2
    return [
        [t12 - t4, t14, t17, t19, t20],
        [t14, t12 + t4, t21, t22, t20],
        [t17, t21, t11, t16, t23],
        [t19, t22, t16, t13, 0.0],
        [t20, t20, t23, 0.0, I_r + t9],
    ]


def cstar(k, s1, c1, s2, c2, eta1, eta2, eta3, dq1, dq2):
    """C*(q, ζ) in closed form (docs/model.md §6; tools/derive_reduced.py)."""
    m_b, I_r, ell, m2, c = k.m_b, k.i_r, k.ell, k.m2, k.c
    t0 = c1 * c2
    t1 = s1 * s2
    t2 = t0 + t1
    t3 = c * dq1
    t4 = ell * m2
    t5 = t3 * t4
    t6 = t2 * t5
    t7 = t0 - t1
    t8 = t5 * t7
    t9 = c * m2
    t10 = ell * t9
    t11 = dq2 * t10
    t12 = t11 * t7
    t13 = t11 * t2
    t14 = 2.0 * c2 * dq2 * s2
    t15 = ell * ell * m2
    t16 = I_r * t14 + t14 * t15
    t17 = t12 - t13 + t16 + t6 + t8
    t18 = 1.0 / (c * c)
    t19 = 0.5 * t18
    t20 = eta2 * t4
    t21 = t2 * t20
    t22 = 2.0 * t21
    t23 = t20 * t7
    t24 = 2.0 * t23
    t25 = eta1 * t4
    t26 = t2 * t25
    t27 = 2.0 * t26
    t28 = t25 * t7
    t29 = 2.0 * t28
    t30 = eta1 - eta2
    t31 = t18 * t30
    t32 = 1.0 / c
    t33 = 0.5 * t32
    t34 = t3 + t30
    t35 = -t34
    t36 = I_r + t15
    t37 = s2 * t36
    t38 = c2 * t37
    t39 = c * dq2
    t40 = t10 * (c * dq1 * s1 * s2 + eta1 * s1 * s2 - eta2 * t1 - t0 * t39)
    t41 = -t12 + t13 + t16 - t6 - t8
    t42 = c * m_b
    t43 = c2 * s1
    t44 = t4 * t43
    t45 = eta2 * t9
    t46 = eta2 * t42
    t47 = eta1 * t43
    t48 = c1 * s2
    t49 = -eta2 * t4 * t43 + t11 * t48 + t3 * t44 + t4 * t47
    t50 = t32 * t4
    t51 = c1 * t30 * t4
    t52 = dq2 * t37
    t53 = c2 * t32
    t54 = t37 * t53
    t55 = s1 * t10 * t30
    t56 = s2 * t18
    return [
        [-t17 * t19, t19 * (t17 - t22 - t24 + t27 + t29),
         t31 * (-c * (m2 + m_b) + c2 * ell * m2 * s1),
         t33 * (ell * eta2 * m2 * t2 + ell * eta2 * m2 * t7 - t17 - t26 - t28),
         t18 * (t35 * t38 + t40)],
        [t19 * (t22 + t24 - t27 - t29 + t41), -t19 * t41, -t31 * (t42 + t44 + t9),
         t33 * (t21 + t23 - t26 - t28 + t41), t18 * (t34 * t38 + t40)],
        [t18 * (c * eta1 * m2 + c * eta1 * m_b - t45 - t46 - t49),
         t18 * (eta1 * t42 + eta1 * t9 - t45 - t46 + t49), 0.0,
         t50 * (c2 * eta2 * s1 - t3 * t43 - t39 * t48 - t47),
         t50 * (c1 * eta2 * s2 - eta1 * t48 - t3 * t48 - t39 * t43)],
        [t53 * (t51 - t52), t53 * (t51 + t52), t30 * t32 * t44, -c2 * t52, t35 * t54],
        [t56 * (c2 * t34 * t36 - t55), t56 * (c2 * t35 * t36 - t55), t30 * t48 * t50,
         t34 * t54, 0.0],
    ]


def friction_regressor(k, zeta):
    """Y_F(ζ), 5×2, with F* = Y_F a (docs/model.md §5)."""
    v_x, v_y, omega = zeta[0] + zeta[1], zeta[2], (zeta[0] - zeta[1]) / k.c
    right = tanh((v_x + omega * k.c) / k.eps_s)
    left = tanh((v_x - omega * k.c) / k.eps_s)
    front = tanh((v_y + omega * k.a_front) / k.eps_s)
    rear = tanh((v_y - omega * k.b_rear) / k.eps_s)
    two_n = 2.0 * k.normal_load
    f_by1 = two_n * (front + rear)
    m_z1 = two_n * (k.a_front * front - k.b_rear * rear)
    f_bx2 = two_n * (right + left)
    m_z2 = two_n * k.c * (right - left)
    return [[m_z1 / k.c, f_bx2 + m_z2 / k.c], [-m_z1 / k.c, f_bx2 - m_z2 / k.c],
            [f_by1, 0.0], [0.0, 0.0], [0.0, 0.0]]


def times(m, x):
    """m x for 5 or 2 columns, each row summed over the columns in order (nalgebra's gemv),
    written out: a loop over the columns costs the step more than its arithmetic."""
    if len(x) == 2:
        x0, x1 = x
        return [r[0] * x0 + r[1] * x1 for r in m]
    x0, x1, x2, x3, x4 = x
    return [r[0] * x0 + r[1] * x1 + r[2] * x2 + r[3] * x3 + r[4] * x4 for r in m]


class PaperController(skidsim.Controller):
    """The paper's law with the scenario's gains and friction estimate; its state is η3r and â."""

    def __init__(self, scenario):
        super().__init__(scenario)
        self.k = scenario.constants
        self.gains = scenario.gains
        self.dt = scenario.dt
        self.exact = scenario.ahat is None
        self.ahat = scenario.initial_friction if self.exact else scenario.ahat
        self.eta3r = scenario.initial_zeta[2]

    def event(self, k, event):
        # With the exact estimate the law is told every terrain change (docs/model.md §11).
        if self.exact and isinstance(event, skidsim.wire.Terrain):
            self.ahat = (event.friction.a1, event.friction.a2)
        if (isinstance(event, skidsim.wire.Noise)
                and event.channel == skidsim.wire.NoiseChannel.ETA3R and event.spec.sigma > 0):
            raise skidsim.ComponentError(
                f"noise on eta3r from step {k}: this port of the law has no generator of it "
                "(the Rust controller service has)")
        super().event(k, event)

    def step(self, k, measured, r):
        K, g = self.k, self.gains
        q, zeta = measured.q, measured.zeta
        theta, dx, dy = q[2], q[0] - r.x_d, q[1] - r.y_d
        st, ct = sin_cos(theta)

        # §8.1 kinematic controller.
        e_x = ct * dx + st * dy
        e_y = -st * dx + ct * dy
        e_theta = wrap_angle(theta - r.theta_d)
        v = zeta[0] + zeta[1]
        omega = (zeta[0] - zeta[1]) / K.c
        se, ce = sin_cos(e_theta)
        sinc, dsinc = sinc_and_derivative(e_theta, se, ce)
        v_r = r.v_d * ce - g.kx * e_x
        omega_r = r.omega_d - g.k1 * e_theta - g.k2 * r.v_d * sinc * e_y
        de_x = omega * e_y + v - r.v_d * ce
        de_y = -omega * e_x + r.v_d * se
        de_theta = omega - r.omega_d
        vdot_r = r.vdot_d * ce - r.v_d * se * de_theta - g.kx * de_x
        omegadot_r = (r.omegadot_d - g.k1 * de_theta
                      - g.k2 * (r.vdot_d * sinc * e_y + r.v_d * dsinc * de_theta * e_y
                                + r.v_d * sinc * de_y))

        # §8.2 arm references.
        qdot_ref = [r.qdot_rd[i] - g.lam[i] * (q[5 + i] - r.q_rd[i]) for i in range(2)]
        qddot_ref = [r.qddot_rd[i] - g.lam[i] * (zeta[3 + i] - r.qdot_rd[i]) for i in range(2)]

        # §8.3 dynamic controller, virtual force held at zero.
        zeta_r = [(v_r + K.c * omega_r) / 2.0, (v_r - K.c * omega_r) / 2.0, self.eta3r,
                  qdot_ref[0], qdot_ref[1]]
        zeta_r_dot = [(vdot_r + K.c * omegadot_r) / 2.0, (vdot_r - K.c * omegadot_r) / 2.0,
                      0.0, qddot_ref[0], qddot_ref[1]]
        e = [zeta[i] - zeta_r[i] for i in range(5)]
        s1, c1 = sin_cos(q[5])
        s2, c2 = sin_cos(q[6])
        m = mstar(K, s1, c1, s2, c2)
        cstar_zeta_r = times(cstar(K, s1, c1, s2, c2, *zeta), zeta_r)
        yf_ahat = times(friction_regressor(K, zeta), self.ahat)
        d = [0.0, 0.0, 0.0, 0.0, K.m2 * K.g * K.ell * c2]
        known = [cstar_zeta_r[i] + d[i] + yf_ahat[i] - (g.kd[i] * e[i] + g.k[i] * sgn(e[i]))
                 for i in range(5)]
        coupling = 0.0
        for j in (0, 1, 3, 4):
            coupling = coupling + m[2][j] * zeta_r_dot[j]
        eta3r_dot = -(coupling + known[2]) / m[2][2]
        zeta_r_dot[2] = eta3r_dot
        m_zeta_r_dot = times(m, zeta_r_dot)
        tau_star = [m_zeta_r_dot[i] + known[i] for i in range(5)]
        bstar = 2.0 / K.r
        u = (tau_star[0] / bstar, tau_star[1] / bstar, tau_star[2], tau_star[3], tau_star[4])

        out = {"u": (u[0], u[1], u[3], u[4]), "u_v": u[2], "eta3r": self.eta3r,
               "ahat": tuple(self.ahat)}
        self.eta3r += self.dt * (eta3r_dot + 0.0)  # + n3, the η3r noise, off (docs/model.md §9)
        return out
