"""A controller of your own in the place of the controller service (docs/components.md).

Subclass :class:`Controller` and give ``skidsim run SCENARIO --controller FILE.py:CLASS``: at
every step k the class gets the measured state and the reference of k and returns the plant's
input of k, (u1, u2, τ1, τ2) in N m. :func:`control_values` checks what it returned and gives
the values of the sample the plant and the recorder take from the controller.

What the recorder records of a component: the measured state it was given; the tracking errors
e_x, e_y, e_θ, e_q1, e_q2 of that state against the reference, computed here as the paper's
controller computes them (docs/model.md §8.1, §8.2), whatever the law; u1, u2, τ1, τ2 as
returned; u_v, η3r, â1, â2 only if the law returns them, else NaN, which means "absent" (the
summary reports no peak for such a column and the plots draw no line).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence, Tuple, Union

from . import wire
from .errors import ComponentError
from .roles import Component, number, numbers_of
from .trig import sin_cos

__all__ = ["Controller", "control_values", "tracking_errors", "MAX_INPUT"]

#: The largest |u1|, |u2|, |τ1|, |τ2| a component may return [N m] (``limits::MAX_TORQUE``).
MAX_INPUT: float = wire.LIMITS["MAX_TORQUE"]

_NAN = float("nan")
_TAU = 2.0 * math.pi

#: What ``step`` may return: (u1, u2, τ1, τ2), or a mapping with ``"u"`` and any of ``"u_v"``,
#: ``"eta3r"``, ``"ahat"`` (a pair) to record besides.
StepResult = Union[Sequence[float], Mapping[str, Any]]


class Controller(Component):
    """The controller role's contract. Override :meth:`step`; the rest has defaults
    (:class:`~skidsim.roles.Component`: the snapshot, deterministic outputs)."""

    def step(self, k: int, measured: wire.State, reference: wire.Reference) -> StepResult:
        """The plant's input of step k from the measured state (``q`` = (x, y, θ, φ1, φ2, q1,
        q2), ``zeta`` = (η1, η2, η3, q̇1, q̇2)) and the reference of k (``wire.Reference``:
        x_d, y_d, θ_d, v_d, ω_d and their derivatives, q_rd, q̇_rd, q̈_rd)."""
        raise NotImplementedError(f"{type(self).__name__} does not define step()")

    def event(self, k: int, event: Any) -> None:
        """An event of the run's log that applies from step k on (``wire.ScheduledEvent.event``),
        called before :meth:`step` of k. The default refuses a delay or a loss of the state link,
        whose effect the controller's process carries (what it receives), and ignores the others:
        they act on the plant, and noise on η3r acts on the paper law's own integrator, which
        another law does not have."""
        if isinstance(event, wire.FaultEvent):
            fault = event.fault
            if isinstance(fault, (wire.LinkDelay, wire.LinkLoss)) and fault.link == wire.Link.STATE:
                raise ComponentError(
                    f"a {type(fault).__name__} fault of the state link applies from step {k}: "
                    "it acts in the controller's process, and this component does not take it "
                    "(override event())")


def tracking_errors(measured: wire.State,
                    reference: wire.Reference) -> Tuple[float, float, float, float, float]:
    """(e_x, e_y, e_θ, e_q1, e_q2) of the measured state against the reference: the platform's
    position error in its own frame, its heading error wrapped into (−π, π] and the arm's joint
    errors (docs/model.md §8.1, §8.2), bit for bit as the Rust controller computes them."""
    q = measured.q
    theta = q[2]
    dx, dy = q[0] - reference.x_d, q[1] - reference.y_d
    st, ct = sin_cos(theta)
    r = math.fmod(math.pi - (theta - reference.theta_d), _TAU)
    if r < 0.0:
        r += _TAU
    return (ct * dx + st * dy, -st * dx + ct * dy, math.pi - r,
            q[5] - reference.q_rd[0], q[6] - reference.q_rd[1])


_INPUTS = ("u1", "u2", "tau1", "tau2")
_EXTRAS = {"u", "u_v", "eta3r", "ahat"}


def _plain_inputs(u: Any) -> bool:
    """Four floats within ±:data:`MAX_INPUT` in a tuple."""
    return type(u) is tuple and len(u) == 4 and all(
        type(v) is float and abs(v) <= MAX_INPUT for v in u)


def _sample(u: Sequence[float], u_v: float, eta3r: float, ahat: Tuple[float, ...],
            measured: wire.State, reference: wire.Reference) -> Tuple[float, ...]:
    """The 25 values of the controller's sample, in the encoder's order."""
    return ((u[0], u[1], u_v, u[2], u[3]) + tracking_errors(measured, reference) + (eta3r,)
            + tuple(ahat) + tuple(measured.q) + tuple(measured.zeta))


def control_values(result: StepResult, measured: wire.State,
                   reference: wire.Reference) -> Tuple[float, ...]:
    """The controller's sample of a step from what ``step`` returned, as the 25 values
    ``skidsim._native.control.encode_control_body`` takes (u, the tracking errors, η3r, â, the
    measured state); :class:`ComponentError` for anything but four finite numbers within
    ±:data:`MAX_INPUT` (and finite extras)."""
    # The common cases at once: plain floats in range (a NaN or an infinity fails these tests
    # and is named by the checks below).
    if _plain_inputs(result):
        return _sample(result, _NAN, _NAN, (_NAN, _NAN), measured, reference)
    if type(result) is dict and len(result) == 4 and _plain_inputs(result.get("u")):
        u, u_v, eta3r, ahat = result["u"], result.get("u_v"), result.get("eta3r"), result.get("ahat")
        if (type(u_v) is float and type(eta3r) is float and type(ahat) is tuple
                and len(ahat) == 2 and type(ahat[0]) is float and type(ahat[1]) is float
                and math.isfinite(u_v) and math.isfinite(eta3r)
                and math.isfinite(ahat[0]) and math.isfinite(ahat[1])):
            return _sample(u, u_v, eta3r, ahat, measured, reference)
    extras: Mapping[str, Any] = {}
    if isinstance(result, Mapping):
        unknown = set(result) - _EXTRAS
        if unknown or "u" not in result:
            raise ComponentError(
                f"step() returned a mapping with keys {sorted(result)}: it takes \"u\" and any "
                "of \"u_v\", \"eta3r\", \"ahat\"")
        extras, result = result, result["u"]
    u1, u2, tau1, tau2 = numbers_of(result, _INPUTS, "(u1, u2, tau1, tau2)")
    for name, v in zip(_INPUTS, (u1, u2, tau1, tau2)):
        if abs(v) > MAX_INPUT:
            raise ComponentError(f"{name} = {v} N m is out of range: allowed ±{MAX_INPUT:g} N m")
    u_v = number(extras["u_v"], "u_v") if "u_v" in extras else _NAN
    eta3r = number(extras["eta3r"], "eta3r") if "eta3r" in extras else _NAN
    ahat = numbers_of(extras["ahat"], ("ahat1", "ahat2"), "ahat") if "ahat" in extras else (_NAN, _NAN)
    return _sample((u1, u2, tau1, tau2), u_v, eta3r, ahat, measured, reference)
