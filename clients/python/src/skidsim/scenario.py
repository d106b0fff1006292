"""The run's scenario as a Python component gets it: the file the time-master sent, validated by
the scenario crate the services use (through ``skidsim._native``), as plain read-only values.
Units are SI throughout (docs/model.md); docs/components.md lists every field."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Optional, Tuple

from . import _native

__all__ = ["Constants", "Gains", "Scenario"]

_model = _native.model


@dataclass(frozen=True)
class Constants:
    """The robot's constants (docs/model.md §1), as the model derives them from its parameters."""

    m_b: float  #: everything that translates with (x, y) but link 2 [kg]
    i_b: float  #: platform and wheels about the vertical axis [kg m²]
    i_k: float  #: one wheel about its axle [kg m²]
    j1: float  #: link 1 about its vertical axis [kg m²]
    m2: float  #: link 2 mass [kg]
    ell: float  #: joint 2 to the centre of mass of link 2 [m]
    i_r: float  #: link 2 about its centre [kg m²]
    c: float  #: half track width [m]
    r: float  #: wheel radius [m]
    a_front: float  #: centre of mass to the front axle [m]
    b_rear: float  #: centre of mass to the rear axle [m]
    g: float  #: gravity [m/s²]
    m_tot: float  #: total mass [kg]
    normal_load: float  #: normal load on each wheel [N]
    eps_s: float  #: width of the smooth sign of the terrain forces [m/s]


@dataclass(frozen=True)
class Gains:
    """The scenario's ``[controller]`` gains (docs/model.md §8), in the order of ζ where a vector."""

    kd: Tuple[float, ...]
    k: Tuple[float, ...]
    k1: float
    k2: float
    kx: float
    lam: Tuple[float, float]  #: Λ, the scenario's ``lambda``


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. ``ahat`` is the fixed friction estimate (a1, a2) of
    ``controller.ahat``, or None when the file says ``"exact"``; ``checkpoint_every`` is in
    steps (0: none); ``toml`` is the file's text, for settings of your own."""

    name: str
    description: str
    steps: int
    dt: float  #: the control period [s]
    substeps: int
    initial_q: Tuple[float, ...]  #: (x, y, θ, φ1, φ2, q1, q2) at step 0
    initial_zeta: Tuple[float, ...]  #: (η1, η2, η3, q̇1, q̇2) at step 0
    gains: Gains
    ahat: Optional[Tuple[float, float]]
    initial_friction: Tuple[float, float]  #: the true terrain (a1, a2) at step 0
    arm_reference: Tuple[float, float]  #: (q1, q2) the arm is held at [rad]
    checkpoint_every: int
    toml: str
    constants: Constants
    #: The trajectory's segments in order, each a mapping: ``from_step``, ``from_time`` [s],
    #: ``start`` ((x, y) [m], or None: where the previous segment ends), ``kind``: ``"line"``
    #: with ``velocity`` (vx, vy) [m/s], or ``"arc"`` with ``center`` (x, y) [m] and ``rate``
    #: [rad/s, > 0 counter-clockwise].
    segments: Tuple[Mapping[str, Any], ...] = ()

    @classmethod
    def from_toml(cls, text: str) -> "Scenario":
        """Validates scenario text; ValueError with the scenario crate's message."""
        d = _model.scenario(text)
        g = d["gains"]
        return cls(
            name=d["name"], description=d["description"], steps=d["steps"], dt=d["dt"],
            substeps=d["substeps"], initial_q=tuple(d["initial"]["q"]),
            initial_zeta=tuple(d["initial"]["zeta"]),
            gains=Gains(kd=tuple(g["kd"]), k=tuple(g["k"]), k1=g["k1"], k2=g["k2"], kx=g["kx"],
                        lam=tuple(g["lambda"])),
            ahat=None if d["ahat"] is None else tuple(d["ahat"]),
            initial_friction=tuple(d["initial_friction"]),
            arm_reference=tuple(d["arm_reference"]), checkpoint_every=d["checkpoint_every"],
            toml=text, constants=Constants(**_model.constants()),
            segments=tuple(d["segments"]),
        )
