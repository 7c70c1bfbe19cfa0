"""Shared base of our pythonfmu adapters: declared ports, fast value access, and a
model description that passes `fmpy validate`.

An adapter lists its ports (name, causality, start value, SI unit, description)
and implements `setup()` (build the model from the parameters and publish the
initial outputs that depend on parameters only), `initial_outputs()` (publish
the initial outputs that depend on the inputs named in `initial_inputs`) and
`step(t, dt)` (advance and publish outputs). This base takes care of what
pythonfmu 0.7 leaves out or does slowly:

* outputs in Initialization Mode (FMI 2.0, 4.2.4): a master may read the
  outputs between fmi2EnterInitializationMode and fmi2ExitInitializationMode,
  after setting parameters and inputs. The first read after a change
  (re)builds the model (`setup`, if a parameter changed) and recomputes the
  outputs from the inputs set so far (`initial_outputs`); exit does the same,
  so the state the first step starts from never depends on how often or in
  which order a master read and set values before;
* units: each Real port carries a `unit` backed by a <UnitDefinitions> entry;
* file parameters: a String parameter whose name is `file` or ends in `_file` or
  `_dir` names a file or folder, and only such a parameter does; it gets the
  declared type PATH_TYPE (a String <SimpleType>), which tells a master that a
  relative value is relative to the file that sets it (docs/interfaces.md);
* a truthful ModelStructure: outputs change only in fmi2DoStep, so no output
  has direct feedthrough (`<Outputs>`: dependencies=""); in Initialization
  Mode an output depends on the parameters and on `initial_inputs`
  (`<InitialUnknowns>`, which pythonfmu omits and fmpy requires);
* value access: values live in one list indexed by value reference, read and
  written without pythonfmu's per-variable getter closures (several us per
  call, paid on every communication step);
* FMI rules: fixed parameters cannot change after initialisation; a tunable
  parameter's change is handed to `on_tunable_change` before the next step;
* errors: an exception in setup or step is logged with the instance name and
  simulation time, then re-raised, which pythonfmu reports as fmi2Fatal;
* the GUID (FMI 2.0, 2.2.1): derived from the declaration (class, ports,
  version), so the same declaration always gives the same GUID. pythonfmu does
  not hand the master's GUID to the slave, so the slave checks the model
  description it was extracted with instead: an instance whose
  modelDescription.xml carries another GUID refuses to instantiate.
"""
from __future__ import annotations

import math
import sys
import traceback
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import ClassVar
from xml.etree import ElementTree
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

# SI base-unit exponents of every unit our ports use (FMI 2.0 <BaseUnit>).
UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "s": {"s": 1},
    "Hz": {"s": -1},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "kg": {"kg": 1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad2/s5": {"rad": 2, "s": -5},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N/s": {"kg": 1, "m": 1, "s": -3},
    "N/(N.m.s)": {"m": -1, "s": -1},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m/(rad.s)": {"kg": 1, "m": 2, "s": -3, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "N.s/m": {"kg": 1, "s": -1},
    "Pa": {"kg": 1, "m": -1, "s": -2},
    "Pa/s": {"kg": 1, "m": -1, "s": -3},
    "m/s2": {"m": 1, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
    "J": {"kg": 1, "m": 2, "s": -2},
}

_TYPES = {bool: Boolean, int: Integer, float: Real, str: String}

# The declared type of file parameters in the model description; cosim.config.PATH_TYPE is
# the master's side of the same contract (tests/test_fmus.py checks that they agree).
PATH_TYPE = "exocosim.Path"


def names_a_path(name: str) -> bool:
    """The naming rule of file parameters: `file`, `*_file`, `*_dir`."""
    return name == "file" or name.endswith(("_file", "_dir"))

# The package the project files were staged as inside an FMU ("exocosim_<digest>",
# see build_fmus.py), "" when the adapters run from the repository.
PACKAGE = __name__.rpartition(".fmus.")[0]


@dataclass(frozen=True)
class Port:
    name: str
    causality: str            # "parameter", "input" or "output"
    start: float | int | bool | str
    unit: str = ""            # Real ports: an SI unit of UNITS, "1" for dimensionless, None for
                              # "the unit of whatever signal it carries" (no unit declared)
    description: str = ""
    tunable: bool = False     # parameters only: may change between steps

    @property
    def pytype(self) -> type:
        return type(self.start)

    @property
    def is_path(self) -> bool:
        return names_a_path(self.name)

    def check(self) -> None:
        if self.pytype not in _TYPES:
            raise TypeError(f"port {self.name}: start must be bool, int, float or str, got {self.pytype.__name__}")
        if self.causality not in ("parameter", "input", "output"):
            raise ValueError(f"port {self.name}: unknown causality {self.causality!r}")
        if self.pytype is float and self.unit is not None and self.unit not in UNITS:
            raise ValueError(f"port {self.name}: unit {self.unit!r} is not in fmu_base.UNITS")
        if not self.description:
            raise ValueError(f"port {self.name}: every port needs a description")
        if self.is_path and (self.causality != "parameter" or self.pytype is not str):
            raise ValueError(f"port {self.name}: a name ending in _file or _dir (or `file`) declares a file "
                             "parameter, which is a String parameter; rename the port")


def parameter(name: str, start, unit: str = "", description: str = "", tunable: bool = False) -> Port:
    return Port(name, "parameter", start, unit, description, tunable)


def input_port(name: str, start, unit: str = "", description: str = "") -> Port:
    return Port(name, "input", start, unit, description)


def output(name: str, unit: str = "", description: str = "", start=0.0) -> Port:
    return Port(name, "output", start, unit, description)


def declared_guid(cls) -> uuid.UUID:
    """A GUID that changes whenever what the model description states changes."""
    ports = [(p.name, p.causality, p.pytype.__name__, repr(p.start), p.unit, p.tunable, p.description)
             for p in cls.ports]
    text = repr((cls.__name__, cls.version, ports, tuple(cls.initial_inputs), cls.default_step))
    return uuid.uuid5(uuid.NAMESPACE_URL, "exocosim:" + text)


def _check_guid(resources: str | None, guid: uuid.UUID) -> None:
    if not resources or Path(resources).name != "resources":
        return                         # not an extracted FMU (pythonfmu's builder instantiates too)
    md = Path(resources).parent / "modelDescription.xml"
    if not md.is_file():
        return
    found = ElementTree.parse(md).getroot().get("guid", "")
    if found.strip("{}") != str(guid):
        raise ValueError(f"GUID mismatch: modelDescription.xml says {found!r}, this model is {str(guid)!r}; "
                         "the model description does not belong to this FMU's model")


class PortSlave(Fmi2Slave):
    """pythonfmu slave driven by a declared port list (see module docstring)."""

    ports: ClassVar[Sequence[Port]] = ()
    initial_inputs: ClassVar[Sequence[str]] = ()   # inputs the initial outputs depend on
    default_step: ClassVar[float] = 1e-3
    author = "exocosim"
    license = "MIT"
    version = "0.1.0"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.guid = declared_guid(type(self))
        _check_guid(self.resources, self.guid)
        if PACKAGE:   # this instance's copy of the project package first (fmus/package_init.py)
            sys.modules[PACKAGE].prefer(self.resources)
        self.values: list = [p.start for p in self.ports]
        self.idx = SimpleNamespace(**{p.name: i for i, p in enumerate(self.ports)})
        self._fixed = {i for i, p in enumerate(self.ports) if p.causality == "parameter" and not p.tunable}
        self._tunable = {i for i, p in enumerate(self.ports) if p.causality == "parameter" and p.tunable}
        self._parameters = frozenset(self._fixed | self._tunable)
        self._changed: set[int] = set()
        self._reads, self._writes = _Request(), _Request(excluded=self._parameters)
        self._initialized = False
        self._inputs = frozenset(i for i, p in enumerate(self.ports) if p.causality == "input")
        self._in_init_mode = False
        self._stale_model = True       # a parameter changed since setup() (or it never ran)
        self._stale_outputs = True     # an input changed since initial_outputs()
        self.time = 0.0
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=self.default_step)
        for i, port in enumerate(self.ports):
            port.check()
            causality = Fmi2Causality[port.causality]
            if port.causality == "parameter":
                variability = Fmi2Variability.tunable if port.tunable else Fmi2Variability.fixed
            elif port.pytype is float:
                variability = Fmi2Variability.continuous
            else:
                variability = Fmi2Variability.discrete
            start = None if port.causality == "output" else port.start
            self.register_variable(_TYPES[port.pytype](
                port.name, causality=causality, variability=variability, description=port.description,
                start=start, getter=(lambda i=i: self.values[i]), setter=(lambda v, i=i: self._set(i, v))))

    def resource(self, *parts: str) -> Path:
        """A project file in this FMU's own resources folder. Not the path of the imported
        module: that may be the identical copy of another FMU, which can be freed first."""
        return Path(self.resources, PACKAGE, *parts)

    # -- value access -----------------------------------------------------------
    def value(self, name: str):
        return self.values[getattr(self.idx, name)]

    def output_writer(self, names: Sequence[str]):
        """A function writing a tuple of values to the outputs `names`, in that order.
        Ports declared contiguously in that order get one slice assignment (it runs
        every step)."""
        idx = [getattr(self.idx, n) for n in names]
        v = self.values
        if idx == list(range(idx[0], idx[0] + len(idx))):
            a, b = idx[0], idx[0] + len(idx)

            def write(values):
                v[a:b] = values
        else:
            def write(values):
                for i, x in zip(idx, values, strict=False):
                    v[i] = x
        return write

    def _set(self, vr: int, value) -> None:
        if self._initialized:
            if vr in self._fixed:
                raise ValueError(f"{self.instance_name}: parameter {self.ports[vr].name} is fixed; "
                                 "it can only be set before initialisation")
            if vr in self._tunable:
                self._changed.add(vr)
        elif vr in self._parameters:
            self._stale_model = True
        elif vr in self._inputs:
            self._stale_outputs = True
        self.values[vr] = value

    def _set_many(self, vrs, values):
        w = self._writes
        if vrs != w.vrs:
            w.learn(vrs)
        if not self._initialized:      # before the first step: track what the initial values depend on
            for vr, x in zip(vrs, values, strict=False):
                self._set(vr, x)
        elif w.run is not None:        # inputs only, consecutive references: one slice
            self.values[w.run] = values
        elif self._parameters.isdisjoint(vrs):
            v = self.values
            for vr, x in zip(vrs, values, strict=False):
                v[vr] = x
        else:
            for vr, x in zip(vrs, values, strict=False):
                self._set(vr, x)

    def get_real(self, vrs):
        if self._in_init_mode:
            self._refresh_initial()
        r = self._reads
        if vrs != r.vrs:
            r.learn(vrs)
        v = self.values
        return v[r.run] if r.run is not None else [v[vr] for vr in vrs]

    def get_integer(self, vrs):
        if self._in_init_mode:
            self._refresh_initial()
        v = self.values
        return [v[vr] for vr in vrs]

    get_boolean = get_string = get_integer

    def set_real(self, vrs, values):
        self._set_many(vrs, values)

    def set_integer(self, vrs, values):
        self._set_many(vrs, values)

    def set_boolean(self, vrs, values):
        self._set_many(vrs, [bool(x) for x in values])

    def set_string(self, vrs, values):
        self._set_many(vrs, values)

    # -- life cycle ---------------------------------------------------------------
    def setup_experiment(self, start_time: float, stop_time=None, tolerance=None):
        self.time = start_time

    def enter_initialization_mode(self):
        self._in_init_mode = True

    def exit_initialization_mode(self):
        self._refresh_initial()
        self._in_init_mode = False
        self._initialized = True

    def _refresh_initial(self) -> None:
        """Bring the initial outputs up to date with the parameters and inputs set so far."""
        if self._stale_model:
            self._guarded("initialisation", self.setup)
            self._stale_model, self._stale_outputs = False, True
        if self._stale_outputs:
            self._guarded("initialisation", self.initial_outputs)
            self._stale_outputs = False

    def do_step(self, current_time: float, step_size: float) -> bool:
        self.time = current_time
        if self._changed:
            changed, self._changed = {self.ports[i].name for i in self._changed}, set()
            self._guarded("parameter change", self.on_tunable_change, changed)
        try:
            self.step(current_time, step_size)
        except Exception as e:
            self._report("step", e)
            raise
        self.time = current_time + step_size
        return True

    def _guarded(self, what: str, f, *args):
        try:
            f(*args)
        except Exception as e:
            self._report(what, e)
            raise

    def _report(self, what: str, e: Exception):
        self.log(f"{self.instance_name}: {what} failed at t={self.time:.6f} s: {e}\n"
                 f"{traceback.format_exc(limit=4)}", Fmi2Status.error)

    # -- to implement ---------------------------------------------------------------
    def setup(self) -> None:
        """Build the model from the parameter values; publish the outputs that depend on them only.
        May run more than once in Initialization Mode (after a parameter changed)."""

    def initial_outputs(self) -> None:
        """Publish the initial outputs that depend on the inputs in `initial_inputs`, at self.time.
        Runs after setup() and again after an input changed, in Initialization Mode: it must not
        advance the model's state."""

    def on_tunable_change(self, names: set[str]) -> None:
        """React to tunable parameters changed since the last step."""

    def step(self, t: float, dt: float) -> None:
        raise NotImplementedError

    # -- model description ------------------------------------------------------------
    def to_xml(self, model_options=None) -> Element:
        root = super().to_xml(model_options if model_options is not None else {})
        by_name = {p.name: p for p in self.ports}
        used_units = []
        paths = False
        for sv in root.find("ModelVariables"):
            port = by_name[sv.get("name")]
            real = sv.find("Real")
            if real is not None and port.unit is not None:
                real.set("unit", port.unit)
                if port.unit not in used_units:
                    used_units.append(port.unit)
            if port.is_path:
                sv.find("String").set("declaredType", PATH_TYPE)
                paths = True
        unit_defs = Element("UnitDefinitions")
        for name in used_units:
            unit = SubElement(unit_defs, "Unit", name=name)
            SubElement(unit, "BaseUnit", **{k: str(v) for k, v in UNITS[name].items()})
        # schema order: CoSimulation, UnitDefinitions, TypeDefinitions, LogCategories, ...
        at = list(root).index(root.find("CoSimulation")) + 1
        root.insert(at, unit_defs)
        if paths:
            types = Element("TypeDefinitions")
            SubElement(SubElement(types, "SimpleType", name=PATH_TYPE,
                                  description="a file or folder; a relative value is relative to the file "
                                              "that sets it"), "String")
            root.insert(at + 1, types)
        structure = root.find("ModelStructure")
        outputs = structure.find("Outputs")
        if outputs is not None:
            index = {sv.get("name"): str(k) for k, sv in enumerate(root.find("ModelVariables"), start=1)}
            unknown_inputs = [n for n in self.initial_inputs if by_name.get(n) is None or
                              by_name[n].causality != "input"]
            if unknown_inputs:
                raise ValueError(f"{type(self).__name__}.initial_inputs: {unknown_inputs} are not input ports")
            knowns = [index[p.name] for p in self.ports if p.causality == "parameter"]
            knowns += [index[n] for n in self.initial_inputs]
            initial = SubElement(structure, "InitialUnknowns")
            for unknown in outputs:
                unknown.set("dependencies", "")       # outputs change in fmi2DoStep only
                SubElement(initial, "Unknown", index=unknown.get("index"),
                           dependencies=" ".join(sorted(knowns, key=int)))
        return root


class _Request:
    """The value references a master asked for last and, if they are consecutive (and none
    is `excluded`), their slice of the value list. A master asks for the same block every
    step; ours asks in reference order and our ports declare inputs and outputs together,
    so that block is one slice: no per-value Python work on the hot path."""

    def __init__(self, excluded: frozenset = frozenset()):
        self.excluded, self.vrs, self.run = excluded, None, None

    def learn(self, vrs: list[int]) -> None:
        consecutive = bool(vrs) and vrs == list(range(vrs[0], vrs[0] + len(vrs)))
        self.vrs = vrs
        self.run = slice(vrs[0], vrs[0] + len(vrs)) if consecutive and self.excluded.isdisjoint(vrs) else None


def finite(name: str, value: float) -> float:
    """Input guard: a clear error instead of a solver blowing up on NaN."""
    if not math.isfinite(value):
        raise ValueError(f"input {name} is not finite ({value})")
    return value
