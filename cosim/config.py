"""System and scenario files (TOML): parse, check every key, resolve paths.

A system file describes the test stand: which FMU fills each component slot,
each slot's step, the step order, the connections (input = output) and default
parameters (or an SSP 1.0 .ssp archive / .ssd file instead: cosim.ssp reads it
into the same). A scenario file names a system file and adds the run: start, stop,
base step, coupling, parameters, recorded variables and scenario events. It can
override any slot, so swapping an FMU is one line:

    [components]
    Task = { fmu = "plc/TaskPLC.fmu" }

A scenario may be written as an override of another: `base = "sysid.toml"` in
[scenario] (a path relative to the file naming it; a base may have a base).
What holds for a chain (root base first, the named file last):

* [scenario] keys, [connections], [parameters] and [metrics] are merged key by
  key, the later file winning; `name` and `base` are the file's own (`name`
  defaults to the file's stem); `record` and `order` are replaced as a whole;
* [components]: a slot's `fmu` and `step` are merged key by key, so an override
  can change a slot's step alone; [[events]] of every file of the chain apply;
* `system` names the system file, so there is one system: that of the last
  file that names it;
* every path (system, FMU, base, and the values of file parameters, see
  resolve_paths) is relative to the folder of the file that writes it, and
  every message about a key names the file that set it;
* a chain that comes back to one of its files is an error naming the file and
  its `scenario.base`.

Every problem raises ScenarioError naming the file and the key. Port-level
checks (that ports exist, types, causalities, units) need the FMUs' model
descriptions and live in cosim.connections.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

SCENARIO_DIR = Path(__file__).parent / "scenarios"
COUPLINGS = ("gauss-seidel", "jacobi")
# The declared type (model description) of a String parameter that names a file or folder;
# fmus/fmu_base.py gives it to ours (by their names: file, *_file, *_dir). A master that knows
# it can tell such a value from any other string: see resolve_paths.
PATH_TYPE = "exocosim.Path"
MAX_STEPS = 1e10          # base steps of one run: 116 simulated days at 1 ms


class ScenarioError(Exception):
    """A problem in a system or scenario file: one line naming the file and the key."""

    def __init__(self, file: Path | str, key: str, message: str):
        self.file, self.key, self.message = str(file), key, message
        super().__init__(f"{file}: {key}: {message}" if key else f"{file}: {message}")


@dataclass(frozen=True)
class ComponentSpec:
    name: str
    fmu: Path
    step: float | None        # s; None = the base step
    source: tuple[str, str]   # (file, key) that defined the FMU, for messages
    step_file: str = ""       # the file that set `step` ("" if none did)


@dataclass(frozen=True)
class Connection:
    dst: tuple[str, str]      # (component, input)
    src: tuple[str, str]      # (component, output)
    source: tuple[str, str]   # (file, key) of the connection, for messages


@dataclass(frozen=True)
class Event:
    time: float
    target: tuple[str, str]   # (component, variable)
    value: Any
    source: tuple[str, str]


@dataclass
class Scenario:
    path: Path
    name: str
    description: str
    system_path: Path | None
    components: dict[str, ComponentSpec]        # in step order
    connections: list[Connection]
    parameters: dict[tuple[str, str], tuple[Any, tuple[str, str]]]   # (comp, var) -> (value, (file, key))
    start: float
    stop: float
    step: float
    coupling: str
    seed: int
    record: list[str] | None                    # None: every output
    record_every: int
    events: list[Event]
    metrics: dict[str, str] = field(default_factory=dict)
    metrics_from: float = 0.0                   # s: metrics ignore what comes before (warm-up)
    realtime: bool = False                      # pace each base step by the wall clock (cosim/pacing.py)
    rtf: float = 1.0                            # real-time factor of the pacing: simulated s per wall s
    warnings: list[str] = field(default_factory=list)   # accepted, but worth saying (summary.json)
    files: list[Path] = field(default_factory=list)     # every file read: the system, then the chain, root first
    origins: dict[str, str] = field(default_factory=dict)   # key ("scenario.record", "metrics.<role>") -> its file
    shared: dict = field(default_factory=dict)   # (comp, var) -> cosim.shared.Shared: the members present

    def file_of(self, key: str) -> str:
        """The file that set a [scenario] or [metrics] key (the scenario file if unknown)."""
        return self.origins.get(key, str(self.path))

    def step_multiple(self, component: str) -> int:
        spec = self.components[component]
        return 1 if spec.step is None else round(spec.step / self.step)

    @property
    def n_steps(self) -> int:
        return round((self.stop - self.start) / self.step)


# -- small typed readers ---------------------------------------------------------
class _Table:
    """A TOML table that remembers where it came from and which keys were read."""

    def __init__(self, data: dict, file: Path, prefix: str = ""):
        self.data, self.file, self.prefix = data, file, prefix

    def key(self, k: str) -> str:
        return f"{self.prefix}{k}"

    def error(self, k: str, message: str) -> ScenarioError:
        return ScenarioError(self.file, self.key(k), message)

    def check_keys(self, allowed: set[str]) -> None:
        for k in self.data:
            if k not in allowed:
                raise self.error(k, f"unknown key; expected one of {', '.join(sorted(allowed))}")

    def get(self, k: str, kind: type | tuple, default=..., what: str = ""):
        if k not in self.data:
            if default is ...:
                raise self.error(k, f"missing; expected {what or _kind_name(kind)}")
            return default
        v = self.data[k]
        if kind is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if not isinstance(v, kind) or (isinstance(v, bool) and kind in (int, float)):
            raise self.error(k, f"expected {what or _kind_name(kind)}, got {v!r}")
        if isinstance(v, float) and not math.isfinite(v):
            raise self.error(k, f"expected a finite number, got {v!r}")
        return v

    def table(self, k: str) -> _Table:
        v = self.get(k, dict, {}, "a table")
        return _Table(v, self.file, f"{self.key(k)}.")


class _Merged(_Table):
    """Tables of an inheritance chain merged key by key (the later file wins); a key's
    errors name the file that set it."""

    def __init__(self, tables: list[_Table], own: set[str] | frozenset[str] = frozenset()):
        data, self.origin = {}, {}
        for t in tables:
            for k, v in t.data.items():
                if k not in own or t is tables[-1]:
                    data[k], self.origin[k] = v, t.file
        super().__init__(data, tables[-1].file, tables[-1].prefix)

    def file_of(self, k: str) -> Path:
        return self.origin.get(k.split("[", 1)[0], self.file)

    def error(self, k: str, message: str) -> ScenarioError:
        return ScenarioError(self.file_of(k), self.key(k), message)


def _kind_name(kind) -> str:
    names = {float: "a number", int: "an integer", str: "a string", dict: "a table", list: "a list", bool: "true/false"}
    if isinstance(kind, tuple):
        return " or ".join(names.get(k, k.__name__) for k in kind)
    return names.get(kind, kind.__name__)


def _load_toml(path: Path, what: str) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ScenarioError(path, "", f"{what} file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(path, "", f"not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise ScenarioError(path, "", f"not UTF-8 text (byte {e.start}); TOML files are UTF-8") from None
    except OSError as e:
        raise ScenarioError(path, "", f"cannot read {what} file: {e.strerror}") from None


def _variable_ref(t: _Table, k: str, text: Any) -> tuple[str, str]:
    if not isinstance(text, str) or text.count(".") < 1 or not all(text.split(".", 1)):
        raise t.error(k, f"expected 'Component.variable', got {text!r}")
    comp, var = text.split(".", 1)
    return comp, var


# -- the files ---------------------------------------------------------------------
def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A path, or the name of a scenario shipped in cosim/scenarios/ (e.g. 'free')."""
    p = Path(name_or_path)
    if p.exists() or p.suffix == ".toml" or len(p.parts) > 1:
        return p
    return SCENARIO_DIR / f"{p}.toml"


TOP_KEYS = {"scenario", "components", "connections", "parameters", "events", "metrics", "shared"}
SCENARIO_KEYS = {"name", "description", "system", "start", "stop", "step", "coupling", "seed", "record",
                 "record_every", "order", "metrics_from", "base", "realtime", "rtf"}
OWN_KEYS = {"name", "base"}     # not inherited


def _chain(path: Path, document: dict | None = None) -> list[_Table]:
    """The scenario file and its bases, as documents, the root base first; `document`: the
    named file's content, already parsed (a scenario built in code, named `path`)."""
    chain, seen = [], []
    while True:
        doc = _Table(document if document is not None else _load_toml(path, "scenario"), path)
        document = None
        doc.check_keys(TOP_KEYS)
        sc = doc.table("scenario")
        sc.check_keys(SCENARIO_KEYS)
        chain.append(doc)
        seen.append(path.resolve())
        if "base" not in sc.data:
            return chain[::-1]
        base = (path.parent / sc.get("base", str, what="a path to a scenario file")).resolve()
        if base in seen:
            loop = " -> ".join(str(p) for p in seen[seen.index(base):] + [base])
            raise sc.error("base", f"inheritance cycle: {loop}")
        if not base.is_file():
            raise sc.error("base", f"no such scenario file: {base}")
        path = base


def load_scenario(name_or_path: str | Path, fmu_dir: Path | None = None,
                  record: list[str] | None = None, realtime: float | None = None,
                  document: dict | None = None) -> Scenario:
    """The scenario, its bases and system, checked. `fmu_dir`: take every component's FMU
    from that folder, by its file name; `record`: record these 'Component.variable' names
    instead of the file's list (overrides in code, e.g. for a build; errors name
    `--fmu-dir` / `--record`); `realtime`: pace the run at this real-time factor
    (`--realtime` / `--rtf`), as `realtime = true` and `rtf` in [scenario] would.
    `document`: the content of the scenario file as tomllib would give it, for a scenario
    built in code (cosim.build.ScenarioBuilder); `name_or_path` then names it in messages,
    and its relative paths are relative to that name's folder."""
    path = Path(name_or_path) if document is not None else resolve_scenario_path(name_or_path)
    chain = _chain(path, document)
    sc = _Merged([d.table("scenario") for d in chain], own=OWN_KEYS)
    components: dict[str, ComponentSpec] = {}
    warnings: list[str] = []
    connections: dict[tuple[str, str], Connection] = {}
    parameters: dict[tuple[str, str], tuple[Any, tuple[str, str]]] = {}   # -> (value, (file, key))
    order: list[str] | None = None
    shared: dict = {}          # cosim.shared: the system's shared parameters
    system_path = None
    if "system" in sc.data:
        system_path = (sc.file_of("system").parent / sc.get("system", str, what="a path to a system file")).resolve()
    if system_path is not None and system_path.suffix.lower() in (".ssp", ".ssd"):
        # an SSP 1.0 system structure, archived or unzipped: cosim/ssp.py reads it
        from .ssp import read_system
        order = read_system(system_path, components, connections, parameters)
    elif system_path is not None:
        sysdoc = _Table(_load_toml(system_path, "system"), system_path)
        sysdoc.check_keys({"system", "components", "connections", "parameters", "shared"})
        st = sysdoc.table("system")
        st.check_keys({"name", "description", "order"})
        order = _name_list(st, "order")
        _read_components(sysdoc.table("components"), components)
        _read_connections(sysdoc.table("connections"), connections, warnings)
        _read_parameters(sysdoc.table("parameters"), parameters)
        from .shared import read_shared
        shared = read_shared(sysdoc.data.get("shared", {}), system_path)
    for d in chain:
        _read_components(d.table("components"), components)
        _read_connections(d.table("connections"), connections, warnings)
        _read_parameters(d.table("parameters"), parameters)
    if fmu_dir is not None:
        components = {n: ComponentSpec(n, (Path(fmu_dir) / c.fmu.name).resolve(), c.step,
                                       ("--fmu-dir", f"components.{n}.fmu"), c.step_file)
                      for n, c in components.items()}
    order = _name_list(sc, "order") or order or list(components)
    if "order" not in sc.data:
        # components the scenario adds to a system step first: they are typically
        # signal sources and controllers, which should precede the plant
        order = [c for c in components if c not in order] + [c for c in order if c in components]
    if not components:
        raise ScenarioError(path, "components", "no components: name a system file or list components")
    missing = [c for c in components if c not in order]
    extra = [c for c in order if c not in components]
    if missing or extra or len(set(order)) != len(order):
        where = sc.key("order") if "order" in sc.data else "order"
        raise ScenarioError(sc.file_of("order"), where, f"must list every component once; missing {missing}, "
                                                         f"unknown {extra}")
    components = {c: components[c] for c in order}

    start = sc.get("start", float, 0.0)
    stop = sc.get("stop", float)
    step = sc.get("step", float)
    if not step > 0:
        raise sc.error("step", f"base step must be > 0 s, got {step}")
    if not stop > start:
        raise sc.error("stop", f"must be > start = {start} s, got {stop}")
    if not (stop - start) / step <= MAX_STEPS:
        raise sc.error("stop", f"(stop - start) / step = {(stop - start) / step:.3g} base steps; at most {MAX_STEPS:g} "
                               "(neither the run's time nor its results table in memory would fit)")
    if not _is_multiple(stop - start, step):
        raise sc.error("stop", f"stop - start = {stop - start} s is not a whole number of base steps of {step} s")
    for spec in components.values():
        if spec.step is not None and not _is_multiple(spec.step, step):
            raise ScenarioError(spec.step_file or path, f"components.{spec.name}.step",
                                f"{spec.step} s is not a whole multiple of the base step {step} s")
    coupling = sc.get("coupling", str, "gauss-seidel")
    if coupling not in COUPLINGS:
        raise sc.error("coupling", f"expected one of {', '.join(COUPLINGS)}, got {coupling!r}")
    if record is not None:     # the override, as if a last file of the chain set it
        sc.data["record"], sc.origin["record"] = list(record), Path("--record")
    record = sc.get("record", list, None, "a list of 'Component.variable' names")
    if record is not None:
        for j, r in enumerate(record):
            _variable_ref(sc, f"record[{j}]", r)
            if r in record[:j]:
                raise sc.error(f"record[{j}]", f"{r!r} is already recorded (record[{record.index(r)}])")
    record_every = sc.get("record_every", int, 1)
    if record_every < 1:
        raise sc.error("record_every", f"expected an integer >= 1, got {record_every}")

    if realtime is not None:   # the override, as if a last file of the chain set it
        sc.data["realtime"], sc.data["rtf"] = True, realtime
        sc.origin["realtime"] = sc.origin["rtf"] = Path("--realtime")
    paced = sc.get("realtime", bool, False)
    rtf = sc.get("rtf", float, 1.0)
    if not rtf > 0:
        raise sc.error("rtf", f"expected a real-time factor > 0 (simulated s per wall-clock s), got {rtf}")
    metrics_from = sc.get("metrics_from", float, start)
    if not start <= metrics_from < stop:
        raise sc.error("metrics_from", f"expected a time in [start, stop) = [{start}, {stop}) s, got {metrics_from}")
    events = sorted((e for d in chain for e in _read_events(d, start, stop)), key=lambda ev: ev.time)
    metrics_t = _Merged([d.table("metrics") for d in chain])
    metrics = {k: metrics_t.get(k, str, what="a 'Component.variable' name") for k in metrics_t.data}
    from .metrics import DEFAULT_SIGNALS
    for k, ref in metrics.items():
        if k not in DEFAULT_SIGNALS:
            raise metrics_t.error(k, f"unknown role; expected one of {', '.join(DEFAULT_SIGNALS)}")
        _variable_ref(metrics_t, k, ref)

    from .shared import apply_shared, chain_overrides
    shared_members = apply_shared(shared, *chain_overrides(chain), components, parameters, events)
    origins = {f"scenario.{k}": str(f) for k, f in sc.origin.items()}
    origins |= {f"metrics.{k}": str(f) for k, f in metrics_t.origin.items()}
    for (comp, var), (file, key) in references(origins, path, connections.values(), parameters, events, record,
                                               metrics):
        if comp not in components:
            raise ScenarioError(file, key, f"unknown component {comp!r} in {comp}.{var}; components are "
                                           f"{', '.join(components)}")
    return Scenario(path=path, name=sc.get("name", str, path.stem), description=sc.get("description", str, ""),
                    system_path=system_path, components=components,
                    connections=list(connections.values()), parameters=parameters, start=start, stop=stop,
                    step=step, coupling=coupling, seed=sc.get("seed", int, 0), record=record,
                    record_every=record_every, events=events, metrics=metrics,
                    metrics_from=metrics_from, realtime=paced, rtf=rtf, warnings=warnings,
                    files=([system_path] if system_path else []) + [d.file for d in chain], origins=origins,
                    shared=shared_members)


def references(origins: dict, path: Path, connections, parameters: dict, events: list, record: list | None,
               metrics: dict):
    """Every (component, variable) a scenario names, with the (file, key) that names it."""
    refs = []
    for c in connections:
        refs += [(c.dst, c.source), (c.src, c.source)]
    refs += [(ref, source) for ref, (_, source) in parameters.items()]
    refs += [(e.target, e.source) for e in events]
    rec = origins.get("scenario.record", str(path))
    refs += [(tuple(r.split(".", 1)), (rec, f"scenario.record[{j}]")) for j, r in enumerate(record or [])]
    refs += [(tuple(r.split(".", 1)), (origins.get(f"metrics.{k}", str(path)), f"metrics.{k}"))
             for k, r in metrics.items()]
    return refs


def resolve_paths(parameters: dict, is_path) -> dict:
    """`parameters` with every value of a file parameter (`is_path(component, variable)`, from
    the FMU's model description) that is a relative path made absolute against the folder of
    the file that set it, as FMU and system paths are. An empty value stays empty (the FMU's
    own default), an absolute one stays as it is."""
    out = {}
    for (comp, var), (value, (file, key)) in parameters.items():
        if isinstance(value, str) and value and not Path(value).is_absolute() and is_path(comp, var):
            value = str((Path(file).parent / value).resolve())
        out[(comp, var)] = (value, (file, key))
    return out


def _is_multiple(x: float, step: float) -> bool:
    n = round(x / step)
    return n >= 1 and abs(n * step - x) <= 1e-9 * max(abs(x), step)


def _name_list(t: _Table, k: str) -> list[str] | None:
    v = t.get(k, list, None, "a list of component names")
    if v is not None and not all(isinstance(x, str) for x in v):
        raise t.error(k, "expected a list of component names")
    return v


def _read_components(t: _Table, out: dict[str, ComponentSpec]) -> None:
    for name in t.data:
        if not name or "." in name or name != name.strip():
            raise t.error(name, "a component name is a non-empty word without dots or surrounding spaces "
                                "(ports are named 'Component.port')")
        ct = t.table(name)
        ct.check_keys({"fmu", "step"})
        if "fmu" in ct.data:
            fmu = (t.file.parent / ct.get("fmu", str, what="a path to an .fmu file")).resolve()
            source = (str(t.file), ct.key("fmu"))
        elif name in out:
            fmu, source = out[name].fmu, out[name].source
        else:
            raise ct.error("fmu", "missing; expected a path to an .fmu file")
        step = ct.get("step", float, out[name].step if name in out else None)
        if step is not None and not step > 0:
            raise ct.error("step", f"expected a step > 0 s, got {step}")
        step_file = str(t.file) if "step" in ct.data else (out[name].step_file if name in out else "")
        out[name] = ComponentSpec(name, fmu, step, source, step_file)


def _read_connections(t: _Table, out: dict[tuple[str, str], Connection], warnings: list[str] | None = None) -> None:
    for dst_text, src_text in t.data.items():
        dst = _variable_ref(t, dst_text, dst_text)
        src = _variable_ref(t, dst_text, src_text)
        if dst in out and warnings is not None and out[dst].src != src:
            old = out[dst]
            warnings.append(f"{t.file}: {t.key(dst_text)}: replaces the connection {dst_text} = {'.'.join(old.src)} "
                            f"of {old.source[0]}")
        out[dst] = Connection(dst, src, (str(t.file), t.key(dst_text)))


def _scalar(t: _Table, k: str, value) -> None:
    if not isinstance(value, (bool, int, float, str)):
        raise t.error(k, f"expected a number, true/false or a string, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise t.error(k, f"expected a finite number, got {value!r}")


def _read_parameters(t: _Table, out: dict) -> None:
    for ref_text, value in t.data.items():
        ref = _variable_ref(t, ref_text, ref_text)
        _scalar(t, ref_text, value)
        out[ref] = (value, (str(t.file), t.key(ref_text)))


def _read_events(doc: _Table, start: float, stop: float) -> list[Event]:
    raw = doc.get("events", list, [], "a list of [[events]] tables")
    events = []
    for j, e in enumerate(raw):
        if not isinstance(e, dict):
            raise doc.error(f"events[{j}]", "expected a table with keys time and set")
        et = _Table(e, doc.file, f"events[{j}].")
        et.check_keys({"time", "set"})
        time = et.get("time", float)
        if not start <= time < stop:
            raise et.error("time", f"expected a time in [start, stop) = [{start}, {stop}) s, got {time}")
        sets = et.table("set")
        if not sets.data:
            raise et.error("set", "expected at least one 'Component.variable' = value")
        for ref_text, value in sets.data.items():
            ref = _variable_ref(sets, ref_text, ref_text)
            _scalar(sets, ref_text, value)
            events.append(Event(time, ref, value, (str(doc.file), sets.key(ref_text))))
    return sorted(events, key=lambda ev: ev.time)
