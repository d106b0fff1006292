"""A run's recorded samples: the 55 columns of ``samples.csv`` (``Sample::COLUMNS`` in
``model/src/sample.rs``), the run digest, and reading ``samples.csv`` back as numpy arrays.

The digest is SHA-256 over every step in order of the step (u64) and the 55 values (f64), each
as its 8 little-endian bytes: a Python recorder built on a :class:`skidsim.Federate` with the
``record/state`` (plant records), reference and ``record/control`` inputs gives the same digest
as ``skidsim record``.

The ``*_meas`` columns are the measured state the controller used (after the sensor and the
state link's faults), the ``*_applied`` ones the input the plant applied (after the control link
and the actuator faults), and ``faults`` the :data:`skidsim.wire.FAULT_FLAGS` of the step.
"""

from __future__ import annotations

import csv
import hashlib
import struct
from pathlib import Path
from typing import Any, Dict, Union

import numpy as np

from .wire import ControllerOutput, PlantRecord, Reference

__all__ = ["COLUMNS", "sample_values", "RunDigest", "read_samples_csv"]

#: The columns of a recorded sample, in order (``samples.csv`` has them, then ``step``).
COLUMNS = (
    "t", "x", "y", "theta", "phi1", "phi2", "q1", "q2", "eta1", "eta2", "eta3", "dq1", "dq2",
    "x_meas", "y_meas", "theta_meas", "phi1_meas", "phi2_meas", "q1_meas", "q2_meas",
    "eta1_meas", "eta2_meas", "eta3_meas", "dq1_meas", "dq2_meas", "x_d", "y_d", "theta_d", "v_d", "omega_d", "q1_d", "q2_d",
    "e_x", "e_y", "e_theta", "e_q1", "e_q2", "u1", "u2", "u_v", "tau1", "tau2", "eta3r",
    "a1", "a2", "ahat1", "ahat2", "eps_eta1", "eps_eta2", "eps_eta3",
    "u1_applied", "u2_applied", "tau1_applied", "tau2_applied", "faults",
)  # fmt: skip

_ROW = struct.Struct(f"<Q{len(COLUMNS)}d")


def sample_values(t: float, plant: PlantRecord, reference: Reference,
                  control: ControllerOutput) -> tuple[float, ...]:
    """The 55 values of :data:`COLUMNS` of one step (``t`` = k * dt), from the plant's record
    (``record/state``), the reference and the controller's output."""
    c = control.terms
    state = plant.sample
    return (
        (t,) + state.truth.q + state.truth.zeta + control.measured.q + control.measured.zeta
        + (reference.x_d, reference.y_d, reference.theta_d, reference.v_d, reference.omega_d)
        + reference.q_rd + (c.e_x, c.e_y, c.e_theta) + c.e_q + c.u
        + (control.eta3r, state.env.friction.a1, state.env.friction.a2,
           control.ahat.a1, control.ahat.a2) + tuple(state.env.disturbance)
        + tuple(plant.applied) + (float(plant.faults | control.faults),)
    )


class RunDigest:
    """The running digest of a run's samples (``RunDigest`` in ``model/src/sample.rs``)."""

    def __init__(self) -> None:
        self._h = hashlib.sha256()
        self.samples = 0

    def add(self, step: int, values: tuple[float, ...]) -> None:
        """Adds the sample of ``step`` (its 55 values, in :data:`COLUMNS` order)."""
        self._h.update(_ROW.pack(step, *values))
        self.samples += 1

    def copy(self) -> "RunDigest":
        """An independent copy (e.g. kept at a checkpoint, to go back to it)."""
        c = RunDigest()
        c._h = self._h.copy()
        c.samples = self.samples
        return c

    def hexdigest(self) -> str:
        """The digest as 64 lowercase hex digits."""
        return self._h.hexdigest()


def read_samples_csv(path: Union[str, Path]) -> Dict[str, "np.ndarray[Any, Any]"]:
    """``samples.csv`` as one numpy array per column (``step`` included)."""
    with open(path, newline="") as f:
        header = next(csv.reader(f))
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(header)}
