"""A plant of your own in the place of the plant service (docs/components.md).

Subclass :class:`Plant` and give ``skidsim run SCENARIO --plant FILE.py:CLASS``: at every step
k the class gets the controller's input of k and the environment of k and returns the true state
at k+1. The runner (:mod:`skidsim.component`) keeps the true state (from the scenario's initial
state), publishes the state sample of every step, to the controller and the recorder, and checks
what the class returned (:func:`state_values`).

What the plant service does besides integrating and a component does not: the sensor's noise
and faults, the control link's faults and the actuators' faults. A component's measured state
is :meth:`Plant.measure`'s (the default: the true state, a perfect sensor), the input it
applies is the controller's as received, and the default :meth:`Plant.event` refuses the events
of those, so that a run never goes on without what its scenario asked for.
"""

from __future__ import annotations

from typing import Any, Tuple

from . import _native, wire
from .errors import ComponentError
from .roles import Component, numbers_of

__all__ = ["Plant", "integrate", "state_values"]

_Q = ("x", "y", "theta", "phi1", "phi2", "q1", "q2")
_ZETA = ("eta1", "eta2", "eta3", "dq1", "dq2")

#: What :meth:`Plant.step` and :meth:`Plant.measure` return: (q, ζ), or a ``wire.State``.
StateResult = Any


class Plant(Component):
    """The plant role's contract. Override :meth:`step`; the rest has defaults.

    The runner starts the true state at the scenario's ``initial_q``, ``initial_zeta`` and
    keeps it (in its snapshots too): the class keeps only what its model needs besides."""

    def step(self, k: int, u: Tuple[float, float, float, float], state: wire.State,
             env: wire.Environment) -> StateResult:
        """The true state at step k+1: (q, ζ), q = (x, y, θ, φ1, φ2, q1, q2) [m, rad], ζ = (η1,
        η2, η3, q̇1, q̇2) [m/s, rad/s], from the true state of k, the input u(k) = (u1, u2, τ1,
        τ2) [N m] held over [t_k, t_k+1), and the environment of k (``env.friction``, the true
        terrain (a1, a2); ``env.disturbance``, ε on the η1, η2, η3 rows [N])."""
        raise NotImplementedError(f"{type(self).__name__} does not define step()")

    def measure(self, k: int, state: wire.State) -> StateResult:
        """The measured state of step k, which the controller gets; the default is the true
        state (a perfect sensor)."""
        return state

    def event(self, k: int, event: Any) -> None:
        """An event of the run's log that applies from step k on, called before the state of k
        is measured. The runner sets the environment from terrain and disturbance events
        itself. The default refuses what the plant service's sensor, control link and
        actuators simulate and a component does not (noise on η1 or η2, a sensor fault, a fault
        of the control link or of an actuator: the run ends, exit 1; override it to take
        them) and ignores the rest (noise on η3r and faults of the state link act in the
        controller)."""
        refused = None
        if isinstance(event, wire.Noise) and event.channel in (wire.NoiseChannel.ETA1,
                                                               wire.NoiseChannel.ETA2):
            refused = f"noise on {event.channel.value}"
        elif isinstance(event, wire.FaultEvent):
            fault = event.fault
            if not (isinstance(fault, (wire.LinkDelay, wire.LinkLoss))
                    and fault.link == wire.Link.STATE):
                refused = f"a {type(fault).__name__} fault"
        if refused is not None:
            raise ComponentError(
                f"{refused} applies from step {k}: the plant service simulates it, and this "
                "component does not take it (override event())")


def state_values(result: StateResult) -> wire.State:
    """The state a plant returned, (q, ζ) or a ``wire.State``, checked: 7 and 5 finite
    numbers; :class:`ComponentError` otherwise."""
    if isinstance(result, wire.State):
        q, zeta = result.q, result.zeta
    else:
        if isinstance(result, (str, bytes)) or not hasattr(result, "__len__") \
                or len(result) != 2:
            raise ComponentError(f"{result!r} is not (q, zeta)")
        q, zeta = result
    return wire.State(q=numbers_of(q, _Q, "q"), zeta=numbers_of(zeta, _ZETA, "zeta"))


def integrate(state: wire.State, u: Tuple[float, float, float, float], env: wire.Environment,
              dt: float, substeps: int) -> Tuple[Tuple[float, ...], Tuple[float, ...]]:
    """The state after one control period as the plant service integrates it (docs/model.md
    §6, the model's RK4 through ``skidsim._native``, with the model's robot constants): (q, ζ)
    from ``state`` with the input ``u`` = (u1, u2, τ1, τ2) [N m] and ``env`` held over dt [s],
    in ``substeps`` steps."""
    q, zeta = _native.model.integrate(
        state.q, state.zeta, u, (env.friction.a1, env.friction.a2), env.disturbance, dt,
        substeps)
    return tuple(q), tuple(zeta)
