"""Times and steps: the one rule by which a time in seconds becomes a step.

A time ``t`` (seconds, finite, >= 0) applies from step ``round(t / dt)``, the quotient computed
in IEEE-754 double precision and rounded **half away from zero** (Rust's ``f64::round``), exactly
as the scenario loader and the time-master's ``inject`` queryable convert it. The conversion is
done once, by the time-master, when the request arrives; the reply says which step (and time
``step * dt``) the event landed at. :func:`step_of` reproduces the rule for a client that wants to
know beforehand. Step k covers ``[k dt, (k+1) dt)``; t_k = k * dt.
"""

from __future__ import annotations

import math

__all__ = ["step_of", "time_of"]


def step_of(t: float, dt: float) -> int:
    """The step a time applies at: ``round(t / dt)``, halves away from zero.

    Raises ValueError for a time that is NaN, infinite or negative, or a dt that is not a
    positive finite number.
    """
    t = float(t)
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt = {dt} must be a finite number > 0 s")
    if not (math.isfinite(t) and t >= 0.0):
        raise ValueError(f"t = {t} must be a finite time >= 0 s")
    x = t / dt
    if not math.isfinite(x):
        raise ValueError(f"t / dt = {x} is not finite")
    k = math.floor(x)
    # x - floor(x) is exact in binary floating point, so this is the true half-away rounding
    # (math.floor(x + 0.5) is not: 0.49999999999999994 + 0.5 rounds up to 1.0).
    if x - k >= 0.5:
        k += 1
    return int(min(k, (1 << 64) - 1))


def time_of(step: int, dt: float) -> float:
    """t_k = k * dt, by multiplication (as the recorder's time column)."""
    return float(step) * float(dt)
