"""Sweep files (TOML): parse, check every key, expand into variants.

A sweep file names a scenario and what varies; every variant is that scenario with
some values replaced:

    [sweep]
    name = "robustness"                      # default: the file's stem
    scenario = "../scenarios/mpc.toml"       # a path relative to this file, or a shipped name ("mpc")
    timeout = 900.0                          # s of wall time per variant (default: none)

    [grid]                                   # every combination of the values
    "Arm.m_payload" = { start = 0.0, stop = 1.0, num = 5 }
    "Muscles.force_scale" = [0.8, 1.0, 1.2]

    [[list]]                                 # one variant per table
    Controller = "ControllerC"

    [random]                                 # n draws, reproducible from the seed
    n = 20
    seed = 1
    "Task.t_start" = { dist = "uniform", low = 0.0, high = 6.0 }
    "Arm.m_payload" = { dist = "normal", mean = 0.5, std = 0.1 }

    [[plot]]
    metric = "M1_std_Nm"
    x = "Arm.m_payload"                      # lines: one per value of the other varied names
    y = "Muscles.force_scale"                # with y: a heat map; x and y: varied names or metrics

What holds:
* a varied name is a scenario parameter ("Component.variable"), a [scenario] setting
  (SETTINGS: `stop`, `seed`, `start`, ...), a whole-component swap (the name of a slot
  of the scenario; the value names an FMU: a bare name is the FMU of that name in the
  folder of the slot's FMU, a path ending in .fmu is relative to the sweep file, or
  a table { fmu = ..., step = ... }), or a shared quantity of the system
  ("shared.task_period", cosim.shared);
* the variants are the Cartesian product of the parts given (grid, list, random), in
  that order, each part alone if it is the only one; a name is varied by one part only;
* a grid's values are listed or spaced linearly ({ start, stop, num }, both ends in);
  the random part draws `n` values of each name in the file's order from one
  numpy.random.default_rng(seed): the same file gives the same variants;
* every problem raises ScenarioError naming the sweep file and the key; what only the
  scenario and its FMUs can tell (a setting out of range, a parameter no FMU has) is
  checked when the variants are resolved (cosim.sweep.variants), named the same way.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import SCENARIO_DIR, ScenarioError, _load_toml, _Table, resolve_scenario_path

# [scenario] settings a sweep may vary (load_scenario checks their values)
SETTINGS = ("start", "stop", "step", "seed", "metrics_from", "coupling", "record_every")
TOP_KEYS = {"sweep", "grid", "list", "random", "plot", "identify"}
SWEEP_KEYS = {"name", "description", "scenario", "timeout", "run_plots"}
DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std")}


@dataclass(frozen=True)
class Plot:
    metric: str
    x: str
    y: str | None
    source: str                       # its key, for messages


@dataclass
class SweepSpec:
    path: Path
    name: str
    description: str
    scenario: Path
    timeout: float | None             # s of wall time per variant
    run_plots: bool                   # each run's own PNGs (cosim run's)
    names: list[str]                  # the varied names, in the file's order
    variants: list[dict[str, Any]]    # name -> value, one dict per variant
    sources: list[dict[str, str]]     # name -> the sweep key that set it, per variant
    plots: list[Plot] = field(default_factory=list)
    identify: dict | None = None      # cosim.sweep.identification's table, checked there

    def kind(self, name: str) -> str:
        """'parameter', 'setting', 'shared' or 'component' (a swap)."""
        if name.startswith("shared."):
            return "shared"
        if "." in name:
            return "parameter"
        return "setting" if name in SETTINGS else "component"


SWEEP_DIR = Path(__file__).resolve().parents[1] / "sweeps"


def resolve_sweep_path(name_or_path: str | Path) -> Path:
    """A path, or the name of a study shipped in cosim/sweeps/ (e.g. 'robustness')."""
    p = Path(name_or_path)
    if p.exists() or p.suffix == ".toml" or len(p.parts) > 1:
        return p
    return SWEEP_DIR / f"{p}.toml"


def load_sweep(path: str | Path) -> SweepSpec:
    """The sweep file (or the name of a shipped study), checked and expanded (see the module's contract)."""
    path = resolve_sweep_path(path)
    doc = _Table(_load_toml(path, "sweep"), path)
    doc.check_keys(TOP_KEYS)
    sw = doc.table("sweep")
    sw.check_keys(SWEEP_KEYS)
    scenario_text = sw.get("scenario", str, what="a scenario file (relative to this file) or a shipped name")
    scenario = _scenario_path(path, scenario_text)
    if not scenario.is_file():
        raise sw.error("scenario", f"no such scenario file: {scenario}")
    timeout = sw.get("timeout", float, None, "a number of seconds > 0")
    if timeout is not None and not timeout > 0:
        raise sw.error("timeout", f"expected a number of seconds > 0, got {timeout}")
    parts: list[tuple[list[dict], list[dict]]] = []     # (values, sources) per part
    owner: dict[str, str] = {}                          # name -> the part that varies it
    if "grid" in doc.data:
        parts.append(_grid(doc.table("grid"), owner))
    if "list" in doc.data:
        parts.append(_list(doc, owner))
    if "random" in doc.data:
        parts.append(_random(doc.table("random"), owner))
    if not parts:
        raise ScenarioError(path, "", "nothing varies: give a [grid], a [[list]] or a [random] table")
    variants, sources = [], []
    for combo in itertools.product(*(list(zip(*p, strict=True)) for p in parts)):
        values, where = {}, {}
        for v, s in combo:
            values.update(v)
            where.update(s)
        variants.append(values)
        sources.append(where)
    names = list(owner)
    spec = SweepSpec(path=path, name=sw.get("name", str, path.stem), description=sw.get("description", str, ""),
                     scenario=scenario, timeout=timeout, run_plots=sw.get("run_plots", bool, True),
                     names=names, variants=variants, sources=sources)
    spec.plots = _plots(doc, names)
    if "identify" in doc.data:
        spec.identify = doc.get("identify", dict, what="a table")
    for name in names:
        _check_name(spec, name, owner[name])
    return spec


def _scenario_path(sweep: Path, text: str) -> Path:
    p = Path(text)
    if p.is_absolute():
        return p
    local = sweep.parent / p
    if local.exists() or p.suffix == ".toml" or len(p.parts) > 1:
        return local.resolve()
    return resolve_scenario_path(SCENARIO_DIR / f"{p}.toml")


def _check_name(spec: SweepSpec, name: str, key: str) -> None:
    file = spec.path
    if not name or name != name.strip():
        raise ScenarioError(file, key, "expected a varied name without surrounding spaces")
    kind = spec.kind(name)
    if kind == "parameter" and not all(name.split(".", 1)):
        raise ScenarioError(file, key, f"expected 'Component.variable', got {name!r}")
    if kind == "shared" and not name[len("shared."):]:
        raise ScenarioError(file, key, "expected 'shared.<quantity>' naming a shared quantity of the system")


def _owned(t: _Table, name: str, owner: dict[str, str]) -> str:
    key = t.key(name)
    if name in owner:
        raise t.error(name, f"already varied by {owner[name]}; a name is varied by one part of the sweep")
    owner[name] = key
    return key


def _value(t: _Table, k: str, v: Any, what: str = "value") -> Any:
    """A value a variant sets: a finite number, true/false, a string, or (a swap) a table."""
    if isinstance(v, float) and not math.isfinite(v):
        raise t.error(k, f"expected a finite number, got {v!r}")
    if isinstance(v, dict):
        allowed = {"fmu", "step"}
        bad = [x for x in v if x not in allowed]
        if bad or "fmu" not in v or not isinstance(v["fmu"], str):
            raise t.error(k, f"a component {what} as a table is {{ fmu = \"path.fmu\", step = seconds }}, got {v!r}")
        step = v.get("step")
        if step is not None and not (isinstance(step, (int, float)) and not isinstance(step, bool) and step > 0):
            raise t.error(k, f"step: expected a number of seconds > 0, got {step!r}")
        return v
    if not isinstance(v, (bool, int, float, str)):
        raise t.error(k, f"expected a number, true/false or a string, got {v!r}")
    return v


def _same_kind(t: _Table, k: str, values: list) -> list:
    """One kind of value per name; integers among floats become floats (a grid 0, 0.5, 1)."""
    def kind(v):
        return "number" if isinstance(v, (int, float)) and not isinstance(v, bool) else type(v).__name__
    kinds = {kind(v) for v in values}
    if len(kinds) > 1:
        raise t.error(k, f"mixes kinds of values ({', '.join(sorted(kinds))}); give one kind")
    if any(isinstance(v, float) for v in values):
        values = [float(v) if kind(v) == "number" else v for v in values]
    return values


def _grid(t: _Table, owner: dict[str, str]) -> tuple[list[dict], list[dict]]:
    if not t.data:
        raise ScenarioError(t.file, "grid", "empty; give name = [values] or name = { start, stop, num }")
    axes = []
    for name, v in t.data.items():
        key = _owned(t, name, owner)
        if isinstance(v, dict) and set(v) == {"start", "stop", "num"}:
            r = t.table(name)
            lo, hi, num = r.get("start", float), r.get("stop", float), r.get("num", int)
            if num < 1:
                raise r.error("num", f"expected an integer >= 1, got {num}")
            values = [float(x) for x in np.linspace(lo, hi, num)]
        elif isinstance(v, list):
            if not v:
                raise t.error(name, "expected at least one value")
            values = _same_kind(t, name, [_value(t, f"{name}[{j}]", x) for j, x in enumerate(v)])
            for j, x in enumerate(values):
                if x in values[:j]:
                    raise t.error(f"{name}[{j}]", f"{x!r} is already in the grid ({name}[{values.index(x)}])")
        else:
            raise t.error(name, f"expected a list of values or {{ start, stop, num }}, got {v!r}")
        axes.append((name, key, values))
    variants, sources = [], []
    for combo in itertools.product(*(vals for _, _, vals in axes)):
        variants.append({name: x for (name, _, _), x in zip(axes, combo, strict=True)})
        sources.append({name: key for name, key, _ in axes})
    return variants, sources


def _list(doc: _Table, owner: dict[str, str]) -> tuple[list[dict], list[dict]]:
    raw = doc.get("list", list, what="a list of [[list]] tables")
    if not raw:
        raise doc.error("list", "expected at least one [[list]] table")
    first: dict[str, str] = {}                         # name -> the first key that sets it
    variants: list[dict] = []
    sources: list[dict] = []
    for j, entry in enumerate(raw):
        if not isinstance(entry, dict) or not entry:
            raise doc.error(f"list[{j}]", "expected a table of name = value (at least one)")
        t = _Table(entry, doc.file, f"list[{j}].")
        values, where = {}, {}
        for name, v in entry.items():
            if name in owner and name not in first:
                raise t.error(name, f"already varied by {owner[name]}; a name is varied by one part of the sweep")
            first.setdefault(name, t.key(name))
            values[name], where[name] = _value(t, name, v), t.key(name)
        if values in variants:
            raise doc.error(f"list[{j}]", f"the same variant as list[{variants.index(values)}]")
        variants.append(values)
        sources.append(where)
    for name, key in first.items():
        owner[name] = key
        having = [v for v in variants if name in v]
        for v, x in zip(having, _same_kind(_Table({}, doc.file), key, [v[name] for v in having]), strict=True):
            v[name] = x
    return variants, sources


def _random(t: _Table, owner: dict[str, str]) -> tuple[list[dict], list[dict]]:
    n = t.get("n", int, what="the number of draws, an integer >= 1")
    if n < 1:
        raise t.error("n", f"expected an integer >= 1, got {n}")
    seed = t.get("seed", int, what="an integer seed (the same seed gives the same draws)")
    rng = np.random.default_rng(seed)
    columns: dict[str, list[float]] = {}
    keys: dict[str, str] = {}
    for name in t.data:
        if name in ("n", "seed"):
            continue
        keys[name] = _owned(t, name, owner)
        d = t.table(name)
        dist = d.get("dist", str, what=f"one of {', '.join(DISTRIBUTIONS)}")
        if dist not in DISTRIBUTIONS:
            raise d.error("dist", f"expected one of {', '.join(DISTRIBUTIONS)}, got {dist!r}")
        d.check_keys({"dist", *DISTRIBUTIONS[dist]})
        a, b = (d.get(k, float) for k in DISTRIBUTIONS[dist])
        if dist == "uniform":
            if not a < b:
                raise d.error("high", f"expected high > low = {a}, got {b}")
            columns[name] = [float(x) for x in rng.uniform(a, b, n)]
        else:
            if not b > 0:
                raise d.error("std", f"expected a standard deviation > 0, got {b}")
            columns[name] = [float(x) for x in rng.normal(a, b, n)]
    if not columns:
        raise ScenarioError(t.file, "random", "no name to draw; give name = { dist = \"uniform\", low, high }")
    variants = [{name: col[j] for name, col in columns.items()} for j in range(n)]
    return variants, [dict(keys) for _ in range(n)]


def _plots(doc: _Table, names: list[str]) -> list[Plot]:
    from .table import metric_names
    raw = doc.get("plot", list, [], "a list of [[plot]] tables")
    known = metric_names()
    plots = []
    for j, entry in enumerate(raw):
        if not isinstance(entry, dict):
            raise doc.error(f"plot[{j}]", "expected a table with keys metric, x and optionally y")
        t = _Table(entry, doc.file, f"plot[{j}].")
        t.check_keys({"metric", "x", "y"})
        metric = t.get("metric", str, what="a metric of summary.json")
        if metric not in known:
            raise t.error("metric", f"unknown metric {metric!r}; expected one of {', '.join(known)}")
        axes = [t.get("x", str, what="a varied name")] + ([t.get("y", str)] if "y" in entry else [])
        for k, name in zip(("x", "y"), axes, strict=False):
            if name not in names and name not in known:
                raise t.error(k, f"{name!r} is neither varied ({', '.join(names)}) nor a metric")
        if len(axes) == 2 and axes[0] == axes[1]:
            raise t.error("y", "the same name as x")
        plots.append(Plot(metric, axes[0], axes[1] if len(axes) == 2 else None, f"plot[{j}]"))
    return plots
