"""Systems and scenarios built in code, checked as the files are.

A ScenarioBuilder collects what a scenario file holds (components from FMU
paths, connections, parameters, events, the run's settings, a system file or a
base scenario to start from) as the document tomllib would read from such a
file, and `build()` hands that document to cosim.config.load_scenario: every
check, and every message, is the files' own. Messages name the builder as the
file (`<scenario NAME>`) and the key the file would have, e.g.
`<scenario sil>: parameters.Cobot.mode: ...`; the port-level checks (ports
exist, causality, types, units) follow when a cosim.simulation.Simulation loads
the FMUs, as for a file.

What holds: a builder with the same content as a file gives the same Scenario
(its `path` aside); relative FMU paths are relative to the working directory
at the time they are added; `system` and `base` also take the name of a system
in cosim/systems or a scenario in cosim/scenarios ("teststand", "free").
"""
from __future__ import annotations

import copy
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .config import SCENARIO_DIR, Scenario, load_scenario, resolve_scenario_path

SYSTEM_DIR = SCENARIO_DIR.parent / "systems"
Value = bool | int | float | str


def _shipped(name_or_path: str | Path, folder: Path) -> str:
    """An absolute path: `name_or_path` itself, or the shipped file of that name in `folder`."""
    p = Path(name_or_path)
    if not (p.exists() or p.suffix or len(p.parts) > 1):
        p = folder / f"{p}.toml"
    return str(p.resolve())


class ScenarioBuilder:
    """A scenario (and, without `system` or `base`, its system) built in code.

    Parameters
    ----------
    name : str
        The scenario's name (summary.json's ``scenario``); messages name the builder
        ``<scenario NAME>``.
    system : str or Path, optional
        A system file (TOML, .ssp, .ssd) or the name of one in cosim/systems.
    base : str or Path, optional
        A scenario this one overrides, as ``base`` in a file: a path or the name of a
        shipped scenario.
    **settings
        Keys of a file's ``[scenario]`` table: ``stop``, ``step``, ``start``,
        ``coupling``, ``record``, ``record_every``, ``metrics_from``, ``seed``,
        ``realtime``, ``rtf``, ``order``, ``description``.

    Examples
    --------
    >>> b = ScenarioBuilder("sil", base="unsupported", stop=12.0)
    >>> b.set_parameter("Cobot.mode", 1).build().stop
    12.0
    """

    def __init__(self, name: str, *, system: str | Path | None = None, base: str | Path | None = None,
                 **settings: Any):
        self.name = name
        head: dict[str, Any] = {"name": name}
        if system is not None:
            head["system"] = _shipped(system, SYSTEM_DIR)
        if base is not None:
            head["base"] = str(resolve_scenario_path(base).resolve())
        head.update(settings)
        self._doc: dict[str, Any] = {"scenario": head}

    @property
    def label(self) -> Path:
        """What messages name as the file."""
        return Path(f"<scenario {self.name}>")

    def _table(self, key: str) -> dict[str, Any]:
        return self._doc.setdefault(key, {})

    def configure(self, **settings: Any) -> ScenarioBuilder:
        """Set keys of the ``[scenario]`` table (``stop=60.0``, ``coupling="jacobi"``, ...)."""
        self._doc["scenario"].update(settings)
        return self

    def add_component(self, name: str, fmu: str | Path, step: float | None = None) -> ScenarioBuilder:
        """Fill slot `name` with the FMU at `fmu` (a new slot, or a swap of the system's),
        stepping every `step` seconds (None: the system's step, or the base step)."""
        entry: dict[str, Any] = {"fmu": str(Path(fmu).resolve())}
        if step is not None:
            entry["step"] = step
        self._table("components")[name] = entry
        return self

    def set_step(self, component: str, step: float) -> ScenarioBuilder:
        """Change a slot's step alone (its FMU stays the system's)."""
        self._table("components").setdefault(component, {})["step"] = step
        return self

    def connect(self, input: str, output: str) -> ScenarioBuilder:
        """Feed ``"Comp.input"`` from ``"Other.output"`` (a file's ``"Comp.input" = "Other.output"``)."""
        self._table("connections")[input] = output
        return self

    def set_parameter(self, name: str, value: Value) -> ScenarioBuilder:
        """The start value of a parameter or an input, ``"Comp.variable"``."""
        self._table("parameters")[name] = value
        return self

    def set_parameters(self, values: Mapping[str, Value]) -> ScenarioBuilder:
        """Several start values at once."""
        for name, value in values.items():
            self.set_parameter(name, value)
        return self

    def set_shared(self, name: str, value: Value) -> ScenarioBuilder:
        """A shared quantity of the system (its ``[shared]`` table: ``F_cap``, ``task_period``, ...)."""
        self._table("shared")[name] = value
        return self

    def add_event(self, time: float, values: Mapping[str, Value]) -> ScenarioBuilder:
        """At `time`, set these inputs or tunable parameters (a file's ``[[events]]``)."""
        self._doc.setdefault("events", []).append({"time": time, "set": dict(values)})
        return self

    def set_metric(self, role: str, name: str) -> ScenarioBuilder:
        """The variable the summary's metrics read for `role` (a file's ``[metrics]``)."""
        self._table("metrics")[role] = name
        return self

    def to_dict(self) -> dict[str, Any]:
        """The scenario file's content, as tomllib would read it (a copy)."""
        return copy.deepcopy(self._doc)

    def build(self) -> Scenario:
        """The scenario, checked as a file with this content would be.

        Raises
        ------
        cosim.config.ScenarioError
            naming ``<scenario NAME>`` (or the system or base file at fault) and the key.
        """
        return load_scenario(self.label, document=self.to_dict())
