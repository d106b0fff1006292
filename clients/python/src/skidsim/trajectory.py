"""A trajectory of your own in the place of the trajectory service (docs/components.md).

Subclass :class:`Trajectory` and give ``skidsim run SCENARIO --trajectory FILE.py:CLASS``: at
every step k the class returns the reference of k, which the controller follows and the
recorder records. It needs no input, so the runner (:mod:`skidsim.component`) computes ahead of
the loop up to the grant's horizon and publishes the references in batches, as the service
does; :func:`reference_values` checks what the class returned.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence, Tuple, Union

from . import wire
from .errors import ComponentError
from .roles import Component, number, numbers_of
from .trig import atan2

__all__ = ["Trajectory", "from_path", "reference_values", "REFERENCE_FIELDS"]

#: The fields of a reference besides ``segment``, in the order of ``wire.Reference``: the
#: position [m] and its first three derivatives, the heading, speed, turn rate and their
#: derivatives [rad, m/s, rad/s, m/s², rad/s²], and the arm's joint references (pairs) [rad,
#: rad/s, rad/s²].
REFERENCE_FIELDS = ("x_d", "y_d", "xdot_d", "ydot_d", "xddot_d", "yddot_d", "xdddot_d",
                    "ydddot_d", "theta_d", "v_d", "omega_d", "vdot_d", "omegadot_d", "q_rd",
                    "qdot_rd", "qddot_rd")
_PAIRS = {"q_rd", "qdot_rd", "qddot_rd"}

#: What ``step`` returns: a ``wire.Reference``, or a mapping of its fields.
StepResult = Union[wire.Reference, Mapping[str, Any]]


class Trajectory(Component):
    """The trajectory role's contract. Override :meth:`step`; the rest has defaults (events
    are ignored: the trajectory service takes none either)."""

    def step(self, k: int) -> StepResult:
        """The reference of step k (t = k·dt): a ``wire.Reference`` or a mapping with
        ``segment`` (the scenario's segment the step belongs to, 1 for the first: the summary
        gives the tracking errors per segment) and every one of :data:`REFERENCE_FIELDS`."""
        raise NotImplementedError(f"{type(self).__name__} does not define step()")


def from_path(segment: int, p: Sequence[float], v: Sequence[float], a: Sequence[float],
              j: Sequence[float], arm: Tuple[float, float]) -> wire.Reference:
    """The reference at a point of a planar path from its position ``p`` [m] and first three
    time derivatives ``v``, ``a``, ``j`` (pairs), the arm held at ``arm`` [rad]: the heading
    along the velocity, the speed, the turn rate and their derivatives, bit for bit as the
    trajectory service computes them (docs/model.md §7; atan2 is the model's). The path must
    move (v ≠ 0)."""
    speed_sq = v[0] * v[0] + v[1] * v[1]
    v_d = math.sqrt(speed_sq)
    omega_d = (v[0] * a[1] - v[1] * a[0]) / speed_sq
    vdot_d = (v[0] * a[0] + v[1] * a[1]) / v_d
    return wire.Reference(
        segment=segment,
        x_d=p[0], y_d=p[1], xdot_d=v[0], ydot_d=v[1], xddot_d=a[0], yddot_d=a[1],
        xdddot_d=j[0], ydddot_d=j[1],
        theta_d=atan2(v[1], v[0]),
        v_d=v_d, omega_d=omega_d, vdot_d=vdot_d,
        omegadot_d=(v[0] * j[1] - v[1] * j[0]) / speed_sq - 2.0 * omega_d * vdot_d / v_d,
        q_rd=(arm[0], arm[1]), qdot_rd=(0.0, 0.0), qddot_rd=(0.0, 0.0),
    )


def reference_values(result: StepResult, segments: int) -> wire.Reference:
    """The reference a trajectory returned, checked: every field there and finite, the segment
    one of the scenario's ``segments`` (counted from 1: the summary's errors are per segment of
    the scenario); :class:`ComponentError` otherwise."""
    if isinstance(result, Mapping):
        get = result.get
        unknown = set(result) - set(REFERENCE_FIELDS) - {"segment"}
        if unknown:
            raise ComponentError(f"step() returned unknown fields {sorted(unknown)}")
    elif isinstance(result, wire.Reference):
        def get(name: str) -> Any:
            return getattr(result, name)
    else:
        raise ComponentError(f"{result!r} is not a wire.Reference or a mapping of its fields")
    values = {}
    for name in ("segment",) + REFERENCE_FIELDS:
        v = get(name)
        if v is None:
            raise ComponentError(f"{name} is missing")
        if name == "segment":
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= segments:
                raise ComponentError(f"segment = {v!r} is out of range: the scenario's "
                                     f"segments are 1 to {segments}")
        elif name in _PAIRS:
            v = numbers_of(v, (f"{name}[0]", f"{name}[1]"), name)
        else:
            v = number(v, name)
        values[name] = v
    return wire.Reference(**values)
