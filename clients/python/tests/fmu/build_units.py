"""Builds the test units (pd_unit.c, plant_unit.c) at test time, so that no unit is committed
or downloaded: gcc compiles the source against the FMI 2.0 headers that FMPy ships, and the
shared object is zipped with its modelDescription.xml, in the platform's binary folder as FMPy
names it.

    python clients/python/tests/fmu/build_units.py OUT_DIR   # pd.fmu, pd-stateless.fmu, plant.fmu

:func:`build_unit` makes the variants the tests need: without state support, and broken ones
(another FMI version, no co-simulation, no binary for this platform).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Tuple

import fmpy

HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Model:
    """A test unit's source and its Real variables in the order of its C enum (inputs, outputs,
    parameters): their value references are 0, 1, … in that order. Every unit also has the
    test hooks (fmi2_unit.h)."""

    identifier: str
    source: str
    inputs: List[Tuple[str, Optional[str]]]
    outputs: List[Tuple[str, Optional[str]]]
    parameters: List[Tuple[str, Optional[str], float]]

    def variables(self) -> List[Tuple[str, int, str, str, Optional[str], object]]:
        """(name, value reference, causality, type, unit, start) of every variable."""
        reals = ([(n, "input", u, 0.0) for n, u in self.inputs]
                 + [(n, "output", u, None) for n, u in self.outputs]
                 + [(n, "parameter", u, start) for n, u, start in self.parameters])
        return ([(n, vr, causality, "Real", u, start)
                 for vr, (n, causality, u, start) in enumerate(reals)]
                + [("fail_at_step", 100, "parameter", "Integer", None, -1),
                   ("crash_at_step", 101, "parameter", "Integer", None, -1),
                   ("crash_marker", 102, "parameter", "String", None, "")])


_TORQUES = [(n, "N.m") for n in ("u1", "u2", "tau1", "tau2")]
_STATE = [("x", "m"), ("y", "m"), ("theta", "rad"), ("phi1", "rad"), ("phi2", "rad"),
          ("q1", "rad"), ("q2", "rad"), ("eta1", "m/s"), ("eta2", "m/s"), ("eta3", "m/s"),
          ("dq1", "rad/s"), ("dq2", "rad/s")]

#: pd_unit.c: PlatformPd's law; the robot's constants start at 0 and are set by the host.
PD = Model(
    "skidsim_pd", "pd_unit.c",
    inputs=[("e_x", "m"), ("e_y", "m"), ("e_theta", "rad"), ("e_q1", "rad"), ("e_q2", "rad"),
            ("eta1", "m/s"), ("eta2", "m/s"), ("dq1", "rad/s"), ("dq2", "rad/s"), ("q2", "rad"),
            ("v_d", "m/s"), ("omega_d", "rad/s"), ("qdot_rd1", "rad/s"),
            ("qdot_rd2", "rad/s")],
    outputs=_TORQUES,
    parameters=[("kp_x", None, 800.0), ("kd_x", None, 600.0), ("kp_theta", None, 3000.0),
                ("kp_y", None, 1500.0), ("kd_theta", None, 600.0), ("kp_q", None, 400.0),
                ("kd_q", None, 60.0), ("ki_x", None, 0.0), ("c", "m", 0.0), ("r", "m", 0.0),
                ("m2", "kg", 0.0), ("g", "m/s2", 0.0), ("ell", "m", 0.0)])

#: plant_unit.c: a plain plant; its constants and initial state are set by the host.
PLANT = Model(
    "skidsim_plant", "plant_unit.c",
    inputs=_TORQUES + [("a1", None), ("a2", None), ("eps_eta1", "N"), ("eps_eta2", "N"),
                       ("eps_eta3", "N")],
    outputs=_STATE,
    parameters=[("m_tot", "kg", 0.0), ("c", "m", 0.0), ("r", "m", 0.0), ("m2", "kg", 0.0),
                ("g", "m/s2", 0.0), ("ell", "m", 0.0), ("i_r", "kg.m2", 0.0)]
    + [(f"initial_{n}", u, 0.0) for n, u in _STATE])


def _variable(name: str, vr: int, causality: str, kind: str, unit: Optional[str],
              start: object) -> str:
    attrs = f'name="{name}" valueReference="{vr}" causality="{causality}"'
    if causality == "parameter":
        attrs += ' variability="fixed" initial="exact"'
    elif causality == "output":
        attrs += ' variability="continuous" initial="calculated"'
    else:
        attrs += ' variability="continuous"'
    inner = f' unit="{unit}"' if unit else ""
    if start is not None:
        inner += f' start="{start}"'
    return f"    <ScalarVariable {attrs}><{kind}{inner}/></ScalarVariable>"


def model_description(model: Model, state: bool = True, fmi_version: str = "2.0",
                      cosimulation: bool = True) -> str:
    """The unit's modelDescription.xml."""
    variables = model.variables()
    identifier = model.identifier
    flag = "true" if state else "false"
    interface = (f'  <CoSimulation modelIdentifier="{identifier}" '
                 f'canHandleVariableCommunicationStepSize="true" '
                 f'canGetAndSetFMUstate="{flag}" canSerializeFMUstate="{flag}"/>'
                 if cosimulation else
                 f'  <ModelExchange modelIdentifier="{identifier}"/>')
    units = sorted({v[4] for v in variables if v[4]})
    outputs = [i + 1 for i, v in enumerate(variables) if v[2] == "output"]
    return "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="{fmi_version}" modelName="{identifier}" '
        f'guid="{{{uuid.uuid4()}}}" generationTool="skidsim tests" '
        'variableNamingConvention="flat" numberOfEventIndicators="0">',
        interface,
        "  <UnitDefinitions>",
        *(f'    <Unit name="{u}"/>' for u in units),
        "  </UnitDefinitions>",
        '  <DefaultExperiment startTime="0" stepSize="0.001"/>',
        "  <ModelVariables>",
        *(_variable(*v) for v in variables),
        "  </ModelVariables>",
        "  <ModelStructure>",
        "    <Outputs>",
        *(f'      <Unknown index="{i}"/>' for i in outputs),
        "    </Outputs>",
        "    <InitialUnknowns>",
        *(f'      <Unknown index="{i}"/>' for i in outputs),
        "    </InitialUnknowns>",
        "  </ModelStructure>",
        "</fmiModelDescription>",
        "",
    ])


def include_dir() -> Path:
    """FMPy's copy of the FMI 2.0 headers (fmi2Functions.h and the two it includes)."""
    d = Path(fmpy.__file__).parent / "c-code"
    if not (d / "fmi2Functions.h").is_file():
        raise FileNotFoundError(f"FMPy {fmpy.__version__} ships no fmi2Functions.h in {d}")
    return d


def compile_binary(model: Model, out: Path, state: bool = True) -> Path:
    """The unit's shared object, compiled with gcc; no contraction of a*b+c into an FMA, so
    that the law gives the bits Python's evaluation gives."""
    cmd = ["gcc", "-shared", "-fPIC", "-O2", "-ffp-contract=off", "-Wall", "-Werror",
           "-I", str(include_dir()), "-I", str(HERE), str(HERE / model.source), "-o", str(out),
           "-lm"]
    if not state:
        cmd.insert(1, "-DSKIDSIM_NO_STATE")
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr}")
    return out


def build_unit(dest: Path, model: Model = PD, state: bool = True, fmi_version: str = "2.0",
               cosimulation: bool = True, binary: bool = True) -> Path:
    """The unit `dest` (a .fmu) of `model`, with or without state support; the other
    arguments make the broken units of the load checks."""
    with tempfile.TemporaryDirectory() as tmp:
        with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml",
                       model_description(model, state, fmi_version, cosimulation))
            if binary:
                so = compile_binary(model, Path(tmp) / f"{model.identifier}.so", state)
                z.write(so, f"binaries/{fmpy.platform}/{model.identifier}.so")
    return dest


if __name__ == "__main__":
    out = Path(sys.argv[1] if len(sys.argv) > 1 else ".")
    out.mkdir(parents=True, exist_ok=True)
    for name, model, state in (("pd.fmu", PD, True), ("pd-stateless.fmu", PD, False),
                               ("plant.fmu", PLANT, True)):
        print(build_unit(out / name, model, state=state))
