"""Builds the test units (pd_unit.c, plant_unit.c) at test time, so that no unit is committed
or downloaded: gcc compiles the source against the FMI 2.0 or 3.0 headers that FMPy ships (in
its ``c-code`` folder), and the shared object is zipped with its modelDescription.xml, in the
platform's binary folder as FMPy names it for that version.

    python clients/python/tests/fmu/build_units.py OUT_DIR
    # pd.fmu, pd-stateless.fmu, plant.fmu (FMI 2.0), pd3.fmu (FMI 3.0)

:func:`build_unit` makes the variants the tests need: FMI 3.0, without state support, and
broken ones (FMI 1.0, no co-simulation, no binary for this platform).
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
    test hooks (unit.h)."""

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
                   ("crash_marker", 102, "parameter", "String", None, ""),
                   ("hang_at_step", 103, "parameter", "Integer", None, -1)])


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


#: The FMI 3.0 type of each FMI 2.0 type of the variables.
_FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "String": "String"}


def _attributes(name: str, vr: int, causality: str) -> str:
    attrs = f'name="{name}" valueReference="{vr}" causality="{causality}"'
    if causality == "parameter":
        return attrs + ' variability="fixed" initial="exact"'
    if causality == "output":
        return attrs + ' variability="continuous" initial="calculated"'
    return attrs + ' variability="continuous"'


def _variable2(name: str, vr: int, causality: str, kind: str, unit: Optional[str],
               start: object) -> str:
    inner = f' unit="{unit}"' if unit else ""
    if start is not None:
        inner += f' start="{start}"'
    return (f"    <ScalarVariable {_attributes(name, vr, causality)}><{kind}{inner}/>"
            "</ScalarVariable>")


def _variable3(name: str, vr: int, causality: str, kind: str, unit: Optional[str],
               start: object) -> str:
    kind3 = _FMI3_TYPES[kind]
    attrs = _attributes(name, vr, causality) + (f' unit="{unit}"' if unit else "")
    if kind3 == "String":
        # A String's start value is an element of its own in FMI 3.0.
        return f'    <String {attrs}><Start value="{start}"/></String>'
    if start is not None:
        attrs += f' start="{start}"'
    return f"    <{kind3} {attrs}/>"


def model_description(model: Model, state: bool = True, fmi_version: str = "2.0",
                      cosimulation: bool = True) -> str:
    """The unit's modelDescription.xml, in the form of FMI 3.0 for "3.0" and of FMI 2.0 for
    any other version (the load checks refuse those by their version only)."""
    variables = model.variables()
    identifier = model.identifier
    fmi3 = fmi_version == "3.0"
    flag = "true" if state else "false"
    state_flags = (f'canGetAndSetFMUState="{flag}" canSerializeFMUState="{flag}"' if fmi3 else
                   f'canGetAndSetFMUstate="{flag}" canSerializeFMUstate="{flag}"')
    interface = (f'  <CoSimulation modelIdentifier="{identifier}" '
                 f'canHandleVariableCommunicationStepSize="true" {state_flags}/>'
                 if cosimulation else
                 f'  <ModelExchange modelIdentifier="{identifier}"/>')
    units = sorted({v[4] for v in variables if v[4]})
    token = f'{{{uuid.uuid4()}}}'
    if fmi3:
        # FMI 3.0 names the outputs by value reference, FMI 2.0 by index (from 1).
        outputs = [v[1] for v in variables if v[2] == "output"]
        header = f'instantiationToken="{token}"'
        structure = [*(f'    <Output valueReference="{vr}"/>' for vr in outputs),
                     *(f'    <InitialUnknown valueReference="{vr}"/>' for vr in outputs)]
        # FMI 3.0 declares the independent variable, time (which the unit does not give).
        independent = ['    <Float64 name="time" valueReference="1000" causality="independent" '
                       'variability="continuous"/>']
        variable = _variable3
    else:
        outputs = [i + 1 for i, v in enumerate(variables) if v[2] == "output"]
        header = f'guid="{token}" numberOfEventIndicators="0"'
        structure = ["    <Outputs>",
                     *(f'      <Unknown index="{i}"/>' for i in outputs),
                     "    </Outputs>",
                     "    <InitialUnknowns>",
                     *(f'      <Unknown index="{i}"/>' for i in outputs),
                     "    </InitialUnknowns>"]
        independent = []
        variable = _variable2
    return "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="{fmi_version}" modelName="{identifier}" {header} '
        'generationTool="skidsim tests" variableNamingConvention="flat">',
        interface,
        "  <UnitDefinitions>",
        *(f'    <Unit name="{u}"/>' for u in units),
        "  </UnitDefinitions>",
        '  <DefaultExperiment startTime="0" stepSize="0.001"/>',
        "  <ModelVariables>",
        *independent,
        *(variable(*v) for v in variables),
        "  </ModelVariables>",
        "  <ModelStructure>",
        *structure,
        "  </ModelStructure>",
        "</fmiModelDescription>",
        "",
    ])


def include_dir() -> Path:
    """FMPy's copy of the FMI 2.0 and 3.0 headers (fmi2Functions.h, fmi3Functions.h and the
    ones they include)."""
    d = Path(fmpy.__file__).parent / "c-code"
    for header in ("fmi2Functions.h", "fmi3Functions.h"):
        if not (d / header).is_file():
            raise FileNotFoundError(f"FMPy {fmpy.__version__} ships no {header} in {d}")
    return d


def compile_binary(model: Model, out: Path, state: bool = True, fmi3: bool = False) -> Path:
    """The unit's shared object, compiled with gcc; no contraction of a*b+c into an FMA, so
    that the law gives the bits Python's evaluation gives."""
    cmd = ["gcc", "-shared", "-fPIC", "-O2", "-ffp-contract=off", "-Wall", "-Werror",
           "-I", str(include_dir()), "-I", str(HERE), str(HERE / model.source), "-o", str(out),
           "-lm"]
    if not state:
        cmd.insert(1, "-DSKIDSIM_NO_STATE")
    if fmi3:
        cmd.insert(1, "-DSKIDSIM_FMI3")
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr}")
    return out


def build_unit(dest: Path, model: Model = PD, state: bool = True, fmi_version: str = "2.0",
               cosimulation: bool = True, binary: bool = True) -> Path:
    """The unit `dest` (a .fmu) of `model` under FMI `fmi_version` (2.0 or 3.0), with or
    without state support; the other arguments make the broken units of the load checks."""
    fmi3 = fmi_version == "3.0"
    # The binaries' folder: FMI 3.0 names the platform by its architecture and system.
    platform = fmpy.platform_tuple if fmi3 else fmpy.platform
    with tempfile.TemporaryDirectory() as tmp:
        with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml",
                       model_description(model, state, fmi_version, cosimulation))
            if binary:
                so = compile_binary(model, Path(tmp) / f"{model.identifier}.so", state, fmi3)
                z.write(so, f"binaries/{platform}/{model.identifier}.so")
    return dest


if __name__ == "__main__":
    out = Path(sys.argv[1] if len(sys.argv) > 1 else ".")
    out.mkdir(parents=True, exist_ok=True)
    for name, model, state, version in (("pd.fmu", PD, True, "2.0"),
                                        ("pd-stateless.fmu", PD, False, "2.0"),
                                        ("plant.fmu", PLANT, True, "2.0"),
                                        ("pd3.fmu", PD, True, "3.0")):
        print(build_unit(out / name, model, state=state, fmi_version=version))
