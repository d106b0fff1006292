"""The model's transcendental functions (the pure-Rust ``libm`` every core uses,
docs/architecture.md), for a Python law that must give the Rust cores' bits: Python's ``math``
and numpy call other implementations, which can differ in the last bit."""

from . import _native

__all__ = ["sin_cos", "tanh"]

#: ``sin_cos(x) -> (sin x, cos x)``.
sin_cos = _native.model.sin_cos
#: ``tanh(x)``.
tanh = _native.model.tanh
