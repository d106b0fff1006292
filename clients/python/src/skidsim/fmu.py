"""FMI co-simulation units in the place of the controller or the plant (docs/components.md,
"FMUs")::

    skidsim run SCENARIO --controller unit.fmu          # or --plant unit.fmu

The unit is hosted by FMPy in the component runner (:mod:`skidsim.component`), through an
adapter class of the role (:class:`FmuController`, :class:`FmuPlant`): at step k it sets the
unit's mapped inputs from the role's inputs of k, calls ``doStep(t_k, dt)`` and takes the
mapped outputs as the role's result of k (u(k) for a controller, the state at k+1 for a plant).

The mapping is the scenario's ``[components.fmu.ROLE]`` (``inputs``, ``outputs``: the role's
name → the unit's variable; ``parameters``: the unit's variable → its value) over a default:
every input, output and parameter of the unit named as the role's (:data:`CONTROLLER`,
:data:`PLANT`). Everything about the unit is checked when it is loaded, before the run starts
(:class:`UnitError`, exit 2 from ``skidsim run``): a zip with a model description, FMI 2.0
or 3.0, co-simulation, a binary for this platform, every mapped variable present with the
right causality, type and unit, every input of the unit fed, and state support where the run
takes checkpoints. What differs between the two versions (FMPy's class, the names of the
calls and of the types, the binaries' folder) is in :class:`_Fmi2` and :class:`_Fmi3` only.

A snapshot is the unit's serialized FMU state (``fmi2GetFMUstate`` + ``fmi2SerializeFMUstate``,
``fmi3GetFMUState`` + ``fmi3SerializeFMUState``), restored in a new process by the
deserialize and set calls. A unit that cannot do both (``canGetAndSetFMUstate``,
``canSerializeFMUstate``; ``…FMUState`` in FMI 3.0) runs only where the run takes no
checkpoints (``checkpoint_every = 0``), since its state could not be got back.

A call into the unit that does not return within :data:`CALL_TIMEOUT` ends the run (the
runner's watchdog, :mod:`skidsim.watchdog`), naming the call and the step.
"""

from __future__ import annotations

import atexit
import pickle
import shutil
import sys
import tempfile
import zipfile
from ctypes import byref
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Type
from xml.etree import ElementTree

from . import wire
from .controller import Controller, tracking_errors
from .errors import ComponentError
from .plant import Plant
from .scenario import Scenario

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.9, 3.10
    import tomli as tomllib  # type: ignore[no-redef]

__all__ = ["UnitError", "Unit", "FmuController", "FmuPlant", "adapter", "CONTROLLER", "PLANT",
           "CALL_TIMEOUT"]

#: Seconds a call into a unit (a step, a state call) may take before the runner ends the run:
#: below the time-master's stall timeout (3 s), after which the run would go back to a
#: checkpoint that a unit blocked in its native code cannot reach.
CALL_TIMEOUT = 2.0


class UnitError(ValueError):
    """A unit that cannot take the role: the message names the unit and what is wrong."""


@dataclass(frozen=True)
class Port:
    """One of the role's inputs or outputs: its FMI type and its unit (None: not checked)."""

    kind: str
    unit: Optional[str]


def _ports(names: str, kind: str, unit: Optional[str]) -> Dict[str, Port]:
    return {name: Port(kind, unit) for name in names.split()}


@dataclass(frozen=True)
class Contract:
    """A role's side of the mapping: what it can feed the unit and what it takes back
    (``required`` of those at least); the parameters it sets are :func:`_parameter_sources`."""

    inputs: Dict[str, Port]
    outputs: Dict[str, Port]
    required: Tuple[str, ...]


_MEASURED = {**_ports("x y", "Real", "m"), **_ports("theta phi1 phi2 q1 q2", "Real", "rad"),
             **_ports("eta1 eta2 eta3", "Real", "m/s"), **_ports("dq1 dq2", "Real", "rad/s")}
_REFERENCE = {
    **_ports("x_d y_d", "Real", "m"), **_ports("xdot_d ydot_d v_d", "Real", "m/s"),
    **_ports("xddot_d yddot_d vdot_d", "Real", "m/s2"),
    **_ports("xdddot_d ydddot_d", "Real", "m/s3"), **_ports("theta_d", "Real", "rad"),
    **_ports("omega_d qdot_rd1 qdot_rd2", "Real", "rad/s"),
    **_ports("omegadot_d qddot_rd1 qddot_rd2", "Real", "rad/s2"),
    **_ports("q_rd1 q_rd2", "Real", "rad"), "segment": Port("Integer", None),
}
_ERRORS = {**_ports("e_x e_y", "Real", "m"), **_ports("e_theta e_q1 e_q2", "Real", "rad")}
_TORQUES = _ports("u1 u2 tau1 tau2", "Real", "N.m")

#: The controller's contract: the measured state, the reference and the tracking errors of
#: step k (the runner's, docs/model.md §8.1–8.2) in; u(k) out, and the terms the paper's law
#: records if the unit has them.
CONTROLLER = Contract(
    inputs={**_MEASURED, **_REFERENCE, **_ERRORS},
    outputs={**_TORQUES, **_ports("u_v eta3r ahat1 ahat2", "Real", None)},
    required=tuple(_TORQUES))

_STATE = ("x", "y", "theta", "phi1", "phi2", "q1", "q2", "eta1", "eta2", "eta3", "dq1", "dq2")

#: The plant's contract: u(k) and the environment of k in; the true state at k+1 out.
PLANT = Contract(
    inputs={**_TORQUES, **_ports("a1 a2", "Real", None),
            **_ports("eps_eta1 eps_eta2 eps_eta3", "Real", "N")},
    outputs={name: _MEASURED[name] for name in _STATE},
    required=_STATE)

_CONTRACTS = {"controller": CONTROLLER, "plant": PLANT}

#: The order in which :func:`_controller_sources` gives the controller's inputs.
_CONTROLLER_ORDER = (
    "x", "y", "theta", "phi1", "phi2", "q1", "q2", "eta1", "eta2", "eta3", "dq1", "dq2",
    "x_d", "y_d", "xdot_d", "ydot_d", "xddot_d", "yddot_d", "xdddot_d", "ydddot_d", "theta_d",
    "v_d", "omega_d", "vdot_d", "omegadot_d", "q_rd1", "q_rd2", "qdot_rd1", "qdot_rd2",
    "qddot_rd1", "qddot_rd2", "e_x", "e_y", "e_theta", "e_q1", "e_q2")
_PLANT_ORDER = ("u1", "u2", "tau1", "tau2", "a1", "a2", "eps_eta1", "eps_eta2", "eps_eta3")


def _controller_sources(measured: wire.State, r: wire.Reference) -> Tuple[float, ...]:
    return (measured.q + measured.zeta
            + (r.x_d, r.y_d, r.xdot_d, r.ydot_d, r.xddot_d, r.yddot_d, r.xdddot_d, r.ydddot_d,
               r.theta_d, r.v_d, r.omega_d, r.vdot_d, r.omegadot_d)
            + tuple(r.q_rd) + tuple(r.qdot_rd) + tuple(r.qddot_rd)
            + tracking_errors(measured, r))


def _parameter_sources(scenario: Scenario) -> Dict[str, float]:
    """What a unit's parameter of the same name is set to by default: the robot's constants
    (docs/model.md §1), the control period ``dt`` and the initial state (``initial_x`` …
    ``initial_dq2``)."""
    sources = dict(vars(scenario.constants))
    sources["dt"] = scenario.dt
    for name, value in zip(_STATE, scenario.initial_q + scenario.initial_zeta):
        sources[f"initial_{name}"] = value
    return sources


def _fmpy() -> Any:
    try:
        import fmpy
        import fmpy.fmi2
        import fmpy.fmi3
    except ImportError:
        raise UnitError("FMPy is needed to host FMUs: pip install 'skidsim[fmu]'") from None
    return fmpy


class UnitLog:
    """The unit's logger: its messages go to stderr (the service's log), the last warning or
    error is kept for the message of a failed call."""

    def __init__(self) -> None:
        self.last: Optional[str] = None

    def say(self, instance: str, status: int, category: Optional[bytes],
            message: Optional[bytes]) -> None:
        """One message of the unit (its status numbered as in FMI 2.0 and 3.0 alike: 0 OK,
        1 warning, 2 discard, 3 error, 4 fatal)."""
        def text_of(b: Optional[bytes]) -> str:
            return (b or b"").decode("utf-8", "replace")
        text = text_of(message)
        print(f"unit {instance} [{text_of(category)}] {text}", file=sys.stderr, flush=True)
        if status >= 1:
            self.last = text

    def take(self) -> str:
        """What the unit last said since the last take, for a message, or nothing."""
        last, self.last = self.last, None
        return "" if last is None else f" (the unit says: {last})"


class _Instance:
    """A running instance of a unit, its binary unpacked in a temporary folder removed at exit:
    the calls the adapter makes, each named in the message of its failure by its FMI name.
    FMPy names its methods as the FMI functions without their prefix, the first letter in lower
    case (``fmi2DoStep``: ``doStep``), which :meth:`call` relies on. What differs between the
    versions is a subclass's (:class:`_Fmi2`, :class:`_Fmi3`)."""

    #: The model description's ``fmiVersion``.
    VERSION = ""
    #: The prefix of the FMI functions.
    PREFIX = ""
    #: This version's types of the role's Real and Integer ports.
    REAL = ""
    INTEGER = ""
    #: The types a parameter may have, with the Python values each takes.
    PARAMETER_TYPES: Dict[str, Tuple[type, ...]] = {}
    #: The state calls' name after Get, Set, Free, Serialize and the deserializing call's.
    STATE = ""
    DESERIALIZE = ""
    #: The capability flags a snapshot needs, as this version's model description spells
    #: them (FMPy reads both versions' into ``canGetAndSetFMUstate``, ``canSerializeFMUstate``).
    STATE_FLAGS: Tuple[str, str] = ("", "")

    @staticmethod
    def binaries(fmpy: Any) -> str:
        """The folder of the binaries for this platform, under ``binaries/``."""
        raise NotImplementedError

    def __init__(self, unit: "Unit", name: str) -> None:
        fmpy = _fmpy()
        unpacked = tempfile.mkdtemp(prefix=f"skidsim-{unit.identifier}-")
        atexit.register(shutil.rmtree, unpacked, True)
        fmpy.extract(str(unit.path), unpacked)
        self.name = name
        self.log = UnitLog()
        #: The FMI call in progress, for the message of one that does not return.
        self.calling: Optional[str] = None
        try:
            self.fmu = self._instantiate(fmpy, unit, unpacked)
        except ComponentError:
            raise
        except Exception as e:  # noqa: BLE001 - FMPy's loader: a missing binary or function
            raise UnitError(f"{unit.path} does not load: {e}{self.log.take()}") from None

    def _instantiate(self, fmpy: Any, unit: "Unit", unpacked: str) -> Any:
        """FMPy's instance of the unit, instantiated, its messages to :attr:`log`, ready for
        its parameters."""
        raise NotImplementedError

    def call(self, what: str, *args: Any) -> Any:
        """The FMI function ``PREFIX + what`` (its first word; the rest, if any, says more in
        the message); a status above warning (discard, error, fatal: FMPy raises) as a
        :class:`ComponentError` that names it, with what the unit last said (the runner adds
        the step)."""
        function = what.split(" ", 1)[0]
        name = f"{self.PREFIX}{what}"
        self.calling = name
        try:
            return getattr(self.fmu, function[0].lower() + function[1:])(*args)
        except Exception as e:  # noqa: BLE001 - FMPy's FMICallException, or ctypes'
            raise ComponentError(f"the unit's {name} failed: {e}{self.log.take()}") from None
        finally:
            self.calling = None

    def initialize(self, parameters: Sequence[Tuple[Any, Any]]) -> None:
        """Sets the parameters (variable, value) and initializes the unit."""
        for var, value in parameters:
            self.call(f"Set{var.type}", [var.valueReference], [value])
        self.call("EnterInitializationMode")
        self.call("ExitInitializationMode")

    def set(self, kind: str, references: Sequence[int], values: Sequence[Any]) -> None:
        self.call(f"Set{kind}", references, values)

    def get_reals(self, references: Sequence[int]) -> List[float]:
        return list(self.call(f"Get{self.REAL}", references))

    def do_step(self, t: float, h: float) -> None:
        """One step over [t, t + h)."""
        self.call(f"DoStep from t = {t:.6g} s", t, h)

    def state(self) -> bytes:
        """The unit's serialized state."""
        state = self.call(f"Get{self.STATE}")
        data = self.call(f"Serialize{self.STATE}", state)
        self.call(f"Free{self.STATE}", state)
        return bytes(data)

    def set_state(self, data: bytes) -> None:
        """Sets the unit's state back to a serialized one."""
        state = self.call(f"{self.DESERIALIZE}{self.STATE}", data)
        self.call(f"Set{self.STATE}", state)
        self.call(f"Free{self.STATE}", state)


class _Fmi2(_Instance):
    """FMI 2.0: ``FMU2Slave``, its logger through FMPy's native proxy (the message is
    variadic), the start time given by ``fmi2SetupExperiment``."""

    VERSION = "2.0"
    PREFIX = "fmi2"
    REAL = "Real"
    INTEGER = "Integer"
    PARAMETER_TYPES = {"Real": (float, int), "Integer": (int,), "Boolean": (bool,),
                       "String": (str,)}
    STATE = "FMUstate"
    DESERIALIZE = "DeSerialize"
    STATE_FLAGS = ("canGetAndSetFMUstate", "canSerializeFMUstate")

    @staticmethod
    def binaries(fmpy: Any) -> str:
        return str(fmpy.platform)

    def _instantiate(self, fmpy: Any, unit: "Unit", unpacked: str) -> Any:
        from fmpy import fmi2
        from fmpy.logging import addLoggerProxy
        fmu = fmi2.FMU2Slave(guid=unit.md.guid, unzipDirectory=unpacked,
                             modelIdentifier=unit.identifier, instanceName=self.name)
        callbacks = fmi2.fmi2CallbackFunctions()

        def logger(env: Any, instance: Optional[bytes], status: int, category: Optional[bytes],
                   message: Optional[bytes]) -> None:
            self.log.say((instance or b"").decode("utf-8", "replace"), status, category,
                         message)
        callbacks.logger = fmi2.fmi2CallbackLoggerTYPE(logger)
        callbacks.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
        callbacks.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmpy.free)
        # FMPy's native proxy formats the variadic message before it reaches Python.
        addLoggerProxy(byref(callbacks))
        fmu.instantiate(visible=False, callbacks=callbacks, loggingOn=False)
        self.fmu = fmu  # for call(), before __init__ sets it
        self.call("SetupExperiment", None, 0.0)
        return fmu


class _Fmi3(_Instance):
    """FMI 3.0: ``FMU3Slave``, instantiated without event mode, early return or intermediate
    variables (a plain fixed-step unit), the start time given at
    ``fmi3EnterInitializationMode`` (FMPy's default, 0); a step after which the unit asks to
    terminate fails, as skidsim runs to the scenario's end."""

    VERSION = "3.0"
    PREFIX = "fmi3"
    REAL = "Float64"
    INTEGER = "Int32"
    PARAMETER_TYPES = {"Float64": (float, int), "Int32": (int,), "Boolean": (bool,),
                       "String": (str,)}
    STATE = "FMUState"
    DESERIALIZE = "Deserialize"
    STATE_FLAGS = ("canGetAndSetFMUState", "canSerializeFMUState")

    @staticmethod
    def binaries(fmpy: Any) -> str:
        return str(fmpy.platform_tuple)

    def _instantiate(self, fmpy: Any, unit: "Unit", unpacked: str) -> Any:
        from fmpy import fmi3
        fmu = fmi3.FMU3Slave(guid=unit.md.guid, unzipDirectory=unpacked,
                             modelIdentifier=unit.identifier, instanceName=self.name)

        def log_message(env: Any, status: int, category: Optional[bytes],
                        message: Optional[bytes]) -> None:
            self.log.say(self.name, status, category, message)
        fmu.instantiate(visible=False, loggingOn=False, logMessage=log_message)
        return fmu

    def do_step(self, t: float, h: float) -> None:
        _event, terminate, _early, last = self.call(f"DoStep from t = {t:.6g} s", t, h)
        if terminate:
            raise ComponentError(f"the unit's fmi3DoStep from t = {t:.6g} s asked to terminate "
                                 f"the simulation at t = {last:.6g} s{self.log.take()}")


#: The FMI versions hosted, by the model description's ``fmiVersion``.
_VERSIONS: Dict[str, Type[_Instance]] = {v.VERSION: v for v in (_Fmi2, _Fmi3)}


class Unit:
    """A unit's file, its model description read and checked for co-simulation under FMI 2.0
    or 3.0 on this platform (:class:`UnitError` otherwise); :meth:`instance` makes a running
    instance."""

    def __init__(self, path: Path) -> None:
        fmpy = _fmpy()
        self.path = path
        if not path.is_file():
            raise UnitError(f"{path}: no such file")
        if not zipfile.is_zipfile(path):
            raise UnitError(f"{path} is not an FMU: not a zip archive")
        with zipfile.ZipFile(path) as z:
            try:
                xml = z.read("modelDescription.xml")
            except KeyError:
                raise UnitError(f"{path} is not an FMU: no modelDescription.xml in it") from None
            files = set(z.namelist())
        try:
            version = ElementTree.fromstring(xml).get("fmiVersion")
        except ElementTree.ParseError as e:
            raise UnitError(f"{path}: its modelDescription.xml is not XML: {e}") from None
        # Checked before FMPy reads it, which reads each version by its own schema.
        api = _VERSIONS.get(version or "")
        if api is None:
            raise UnitError(f"{path} is an FMI {version} unit: skidsim hosts FMI "
                            f"{' and '.join(_VERSIONS)} co-simulation units")
        #: The unit's FMI version's calls.
        self.api = api
        try:
            md = fmpy.read_model_description(str(path), validate=True)
        except Exception as e:  # noqa: BLE001 - FMPy's parser and validator raise several kinds
            raise UnitError(f"{path}: its modelDescription.xml does not read: {e}") from None
        if md.coSimulation is None:
            raise UnitError(f"{path} has no co-simulation interface (model exchange only): "
                            "skidsim steps units with doStep")
        self.md = md
        self.identifier = md.coSimulation.modelIdentifier
        binary = f"binaries/{api.binaries(fmpy)}/{self.identifier}{fmpy.sharedLibraryExtension}"
        if binary not in files:
            raise UnitError(f"{path} has no binary for this platform: {binary} is missing")
        cs = md.coSimulation
        #: The capability flags a snapshot needs that the unit does not declare.
        self.missing_state = [
            flag for flag, read in zip(api.STATE_FLAGS,
                                       ("canGetAndSetFMUstate", "canSerializeFMUstate"))
            if not getattr(cs, read)]
        self.variables = {v.name: v for v in md.modelVariables}

    def instance(self, name: str) -> _Instance:
        """An instance of the unit, instantiated, ready for its parameters."""
        return self.api(self, name)


@dataclass(frozen=True)
class UnitMapping:
    """The role's inputs and outputs by the unit's value references, and the parameters set
    before initialization: (variable, value)."""

    inputs: Dict[str, Any]
    outputs: Dict[str, Any]
    parameters: List[Tuple[Any, Any]]


def _mapping_table(scenario: Scenario, role: str) -> Mapping[str, Any]:
    data = tomllib.loads(scenario.toml)
    return data.get("components", {}).get("fmu", {}).get(role, {})


def _check_variable(unit: Unit, var: Any, port: Port, causality: str, what: str) -> None:
    if var.causality != causality:
        raise UnitError(f"{unit.path}: {what} is the unit's `{var.name}`, whose causality is "
                        f"{var.causality}, not {causality}")
    # The role's Real and Integer under the unit's version's names.
    kind = unit.api.REAL if port.kind == "Real" else unit.api.INTEGER
    if var.type != kind:
        raise UnitError(f"{unit.path}: {what} is the unit's `{var.name}`, of type {var.type}, "
                        f"not {kind}")
    declared = var.unit or (var.declaredType.unit if var.declaredType is not None else None)
    if port.unit is not None and declared and declared != port.unit:
        raise UnitError(f"{unit.path}: {what} is in {port.unit}, the unit's `{var.name}` in "
                        f"{declared}")


def _parameter_value(unit: Unit, var: Any, value: Any) -> Any:
    allowed = unit.api.PARAMETER_TYPES.get(var.type, ())
    if isinstance(value, bool) and var.type != "Boolean" or not isinstance(value, allowed):
        raise UnitError(f"{unit.path}: parameter `{var.name}` is {var.type}, and is given "
                        f"{value!r}")
    return float(value) if var.type == unit.api.REAL else value


def map_unit(unit: Unit, scenario: Scenario, role: str) -> UnitMapping:
    """The role's mapping onto the unit: the scenario's table over the default one, every
    entry checked against the unit's variables."""
    contract = _CONTRACTS[role]
    table = _mapping_table(scenario, role)
    where = f"[components.fmu.{role}]"
    mapped: Dict[str, Dict[str, Any]] = {}
    for side, ports, causality in (("inputs", contract.inputs, "input"),
                                   ("outputs", contract.outputs, "output")):
        given = dict(table.get(side, {}))
        for name in given:
            if name not in ports:
                raise UnitError(f"{where} {side}: the {role} has no {side[:-1]} `{name}`; it "
                                f"has {', '.join(ports)}")
        used = set(given.values())
        # The default: the role's names that the unit has, where the table says nothing else.
        for name in ports:
            var = unit.variables.get(name)
            if name not in given and name not in used and var is not None \
                    and var.causality == causality:
                given[name] = name
        side_map = {}
        for name, var_name in given.items():
            var = unit.variables.get(var_name)
            if var is None:
                raise UnitError(f"{unit.path} has no variable `{var_name}` (the {role}'s "
                                f"{side[:-1]} `{name}`)")
            _check_variable(unit, var, ports[name], causality, f"the {role}'s {side[:-1]} "
                                                             f"`{name}`")
            side_map[name] = var
        mapped[side] = side_map
    fed: Dict[str, str] = {}
    for name, var in mapped["inputs"].items():
        if var.name in fed:
            raise UnitError(f"{unit.path}: its input `{var.name}` is fed twice, by the {role}'s "
                            f"`{fed[var.name]}` and `{name}`")
        fed[var.name] = name
    for var in unit.md.modelVariables:
        if var.causality == "input" and var.name not in fed:
            raise UnitError(f"{unit.path}: its input `{var.name}` is fed by nothing: name it in "
                            f"{where} inputs, as one of the {role}'s")
    for name in contract.required:
        if name not in mapped["outputs"]:
            raise UnitError(f"{unit.path} gives no `{name}`: the {role}'s output `{name}` must "
                            f"be one of the unit's outputs (named so, or in {where} outputs)")
    if ("ahat1" in mapped["outputs"]) != ("ahat2" in mapped["outputs"]):
        raise UnitError(f"{unit.path}: ahat1 and ahat2 are mapped together or not at all")
    sources = _parameter_sources(scenario)
    parameters = []
    given_parameters = dict(table.get("parameters", {}))
    for var in unit.md.modelVariables:
        if var.causality != "parameter":
            continue
        if var.name in given_parameters:
            parameters.append((var, _parameter_value(unit, var, given_parameters.pop(var.name))))
        elif var.name in sources and var.type == unit.api.REAL:
            parameters.append((var, sources[var.name]))
    if given_parameters:
        name = next(iter(given_parameters))
        var = unit.variables.get(name)
        why = "no variable" if var is None else f"a variable of causality {var.causality}"
        raise UnitError(f"{unit.path}: {where} parameters sets `{name}`, {why} of the unit, "
                        "not a parameter")
    return UnitMapping(mapped["inputs"], mapped["outputs"], parameters)


class _UnitAdapter:
    """What the roles' adapters share: the unit's instance, its mapping, its steps and its
    snapshots. A subclass of :func:`adapter` names the unit (``UNIT``)."""

    UNIT: Unit
    ROLE = ""
    #: The runner's limit on a call into the unit (:class:`skidsim.roles.Component`).
    call_timeout: Optional[float] = CALL_TIMEOUT

    def _start(self, scenario: Scenario) -> None:
        unit = self.UNIT
        if unit.missing_state and scenario.checkpoint_every > 0:
            raise UnitError(
                f"{unit.path} cannot give its state for the run's checkpoints: "
                f"{' and '.join(unit.missing_state)} false in its modelDescription.xml. "
                "Run it with checkpoint_every = 0 in the scenario (no recovery: a lost process "
                "fails the run)")
        self.mapping = map_unit(unit, scenario, self.ROLE)
        self.dt = scenario.dt
        self.instance = unit.instance(self.ROLE)
        self._steps = 0
        self.instance.initialize(self.mapping.parameters)
        self._in_real = [v.valueReference for v in self.mapping.inputs.values()
                         if v.type == unit.api.REAL]
        self._in_integer = [v.valueReference for v in self.mapping.inputs.values()
                            if v.type == unit.api.INTEGER]
        self._out = [v.valueReference for v in self.mapping.outputs.values()]

    def stuck(self) -> str:
        calling = self.instance.calling
        return "" if calling is None else f" (in the unit's {calling})"

    def _do_step(self, k: int, reals: Sequence[float], integers: Sequence[int]) -> List[float]:
        """The unit's outputs after its step over [t_k, t_k+1) from these inputs."""
        unit = self.instance
        if reals:
            unit.set(unit.REAL, self._in_real, reals)
        if integers:
            unit.set(unit.INTEGER, self._in_integer, integers)
        unit.do_step(k * self.dt, self.dt)
        out = unit.get_reals(self._out)
        self._steps += 1
        return out

    def snapshot(self) -> bytes:
        if self.UNIT.missing_state:
            # Only the check before the run takes it (the run has no checkpoints): nothing
            # computed yet, nothing to keep.
            return pickle.dumps((self.UNIT.md.guid, self._steps, None), protocol=4)
        return pickle.dumps((self.UNIT.md.guid, self._steps, self.instance.state()), protocol=4)

    def restore(self, snapshot: bytes) -> None:
        guid, steps, data = pickle.loads(snapshot)
        if guid != self.UNIT.md.guid:
            raise ComponentError(f"the snapshot is of the unit {guid}, not of "
                                 f"{self.UNIT.path} ({self.UNIT.md.guid})")
        if data is None:
            if steps != self._steps:
                raise ComponentError("the unit cannot set its state back")
            return
        self.instance.set_state(data)
        self._steps = steps


class FmuController(_UnitAdapter, Controller):
    """A unit as the controller: the mapped inputs of step k, ``doStep(t_k, dt)``, u(k) (and the
    recorded terms the unit gives) from its outputs."""

    ROLE = "controller"

    def __init__(self, scenario: Scenario) -> None:
        Controller.__init__(self, scenario)
        self._start(scenario)
        order = {name: i for i, name in enumerate(_CONTROLLER_ORDER)}
        self._real_index = [order[n] for n, v in self.mapping.inputs.items()
                            if v.type == self.UNIT.api.REAL]
        self._segment = any(v.type == self.UNIT.api.INTEGER for v in self.mapping.inputs.values())
        outputs = list(self.mapping.outputs)
        self._u = [outputs.index(n) for n in ("u1", "u2", "tau1", "tau2")]
        self._extras = {n: outputs.index(n) for n in ("u_v", "eta3r") if n in outputs}
        self._ahat = ([outputs.index("ahat1"), outputs.index("ahat2")]
                      if "ahat1" in outputs else None)

    def step(self, k: int, measured: wire.State, reference: wire.Reference) -> Any:
        sources = _controller_sources(measured, reference)
        out = self._do_step(k, [sources[i] for i in self._real_index],
                            [reference.segment] if self._segment else [])
        u = tuple(out[i] for i in self._u)
        if not self._extras and self._ahat is None:
            return u
        result: Dict[str, Any] = {"u": u}
        for name, i in self._extras.items():
            result[name] = out[i]
        if self._ahat is not None:
            result["ahat"] = (out[self._ahat[0]], out[self._ahat[1]])
        return result


class FmuPlant(_UnitAdapter, Plant):
    """A unit as the plant: u(k) and the environment of k in, ``doStep(t_k, dt)``, the true state
    at k+1 from its outputs. The unit keeps its own state; it starts from the scenario's initial
    state through its parameters ``initial_x`` … ``initial_dq2`` (or the mapping's)."""

    ROLE = "plant"

    def __init__(self, scenario: Scenario) -> None:
        Plant.__init__(self, scenario)
        self._start(scenario)
        order = {name: i for i, name in enumerate(_PLANT_ORDER)}
        self._real_index = [order[n] for n in self.mapping.inputs]
        outputs = list(self.mapping.outputs)
        self._state = [outputs.index(n) for n in _STATE]
        # The runner starts the true state at the scenario's: the unit must start there too.
        start = self.instance.get_reals(self._out)
        initial = scenario.initial_q + scenario.initial_zeta
        for name, i, want in zip(_STATE, self._state, initial):
            if start[i] != want:
                var = self.mapping.outputs[name].name
                raise UnitError(f"{self.UNIT.path}: its `{var}` starts at {start[i]!r}, the "
                                f"scenario's initial {name} is {want!r}: the unit takes it "
                                f"through a parameter initial_{name} (or the mapping's "
                                "parameters)")

    def step(self, k: int, u: Tuple[float, float, float, float], state: wire.State,
             env: wire.Environment) -> Any:
        sources = u + (env.friction.a1, env.friction.a2) + tuple(env.disturbance)
        out = self._do_step(k, [sources[i] for i in self._real_index], [])
        values = [out[i] for i in self._state]
        return tuple(values[:7]), tuple(values[7:])


_ADAPTERS: Dict[str, Type[Any]] = {"controller": FmuController, "plant": FmuPlant}


def adapter(path: Path, role: str) -> Type[Any]:
    """The adapter class of ``role`` for the unit at ``path``, its model description checked
    (:class:`UnitError`)."""
    if role not in _ADAPTERS:
        raise UnitError(f"{path}: an FMU takes the controller's or the plant's place, not the "
                        f"{role}'s")
    unit = Unit(path)
    return type(f"{_ADAPTERS[role].__name__}_{unit.identifier}", (_ADAPTERS[role],),
                {"UNIT": unit})
