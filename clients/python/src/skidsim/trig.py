"""The model's transcendental functions (the pure-Rust ``libm`` every core uses,
docs/architecture.md), for a Python law that must give the Rust cores' bits: Python's ``math``
and numpy call other implementations, which can differ in the last bit."""

from . import _native

__all__ = ["atan2", "hypot", "sin_cos", "tanh"]

#: ``sin_cos(x) -> (sin x, cos x)``.
sin_cos = _native.model.sin_cos
#: ``tanh(x)``.
tanh = _native.model.tanh
#: ``atan2(y, x)``.
atan2 = _native.model.atan2
#: ``hypot(x, y)``: √(x² + y²) as the trajectory computes an arc's radius (CPython's
#: ``math.hypot`` has an algorithm of its own).
hypot = _native.model.hypot
