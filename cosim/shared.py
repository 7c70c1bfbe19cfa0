"""Shared parameters: one physical quantity that the parameters of several components
state, declared once per system and set in all of them.

The cobot's force cap limits what the MPC may plan (Cobot.F_cap, Controller.F_cap);
the task period is the cobot's profile period too (Task.period,
Cobot.profile_period); the Task's inverse muscle model uses the force law the
muscles follow (Task.force_law, Muscles.force_law). A system file declares each
such quantity once:

    [shared]
    F_cap = { value = 150.0, unit = "N", parameters = ["Cobot.F_cap", "Controller.F_cap"] }
    muscle_force_law = { value = "datasheet", parameters = ["Task.force_law", "Muscles.force_law"] }

and the loader sets every listed parameter of the components the scenario has (a
member whose component is not in the run is skipped: `free` has no Controller). A
scenario changes the value in one place, under its own `[shared]` table
(`F_cap = 100.0`). Setting a member on its own, to another value, in a
`[parameters]` table or by an event, is refused (a ScenarioError naming the key and
the shared quantity): it would let one component work to a limit the others do not
know of. Setting it to the shared value is accepted.

A value is a finite number or a non-empty string (a string takes no unit); a
scenario's value must be of the kind the system declared. Whether a component
accepts it (a string out of its list, a number out of range) is the FMU's check
at initialisation, reported against the key that set the value.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .config import Event, ScenarioError

KEYS = {"value", "unit", "description", "parameters"}


@dataclass(frozen=True)
class Shared:
    name: str
    value: float | int | str
    unit: str
    members: tuple[tuple[str, str], ...]     # (component, parameter)
    source: tuple[str, str]                  # (file, key) of the value in force


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _value(value: Any, file, key: str, like: float | int | str | None = None) -> float | int | str:
    """A shared value: a finite number or a non-empty string; of the kind of `like` if given
    (a scenario's value for a quantity the system declared)."""
    if isinstance(like, str) or (like is None and isinstance(value, str)):
        if not isinstance(value, str) or not value:
            raise ScenarioError(file, key, f"expected a non-empty string, got {value!r}")
        return value
    if not _is_number(value) or not math.isfinite(value):
        what = "a finite number" if like is not None else "a finite number or a non-empty string"
        raise ScenarioError(file, key, f"expected {what}, got {value!r}")
    return value


def read_shared(data: Any, file: Path) -> dict[str, Shared]:
    """The system file's [shared] table."""
    if not isinstance(data, dict):
        raise ScenarioError(file, "shared", f"expected a table, got {data!r}")
    out: dict[str, Shared] = {}
    owner: dict[tuple[str, str], str] = {}
    for name, entry in data.items():
        key = f"shared.{name}"
        if not isinstance(entry, dict):
            raise ScenarioError(file, key, "expected a table with keys value, parameters (unit, description)")
        for k in entry:
            if k not in KEYS:
                raise ScenarioError(file, f"{key}.{k}", f"unknown key; expected one of {', '.join(sorted(KEYS))}")
        for k in ("value", "parameters"):
            if k not in entry:
                raise ScenarioError(file, f"{key}.{k}", "missing")
        value = _value(entry["value"], file, f"{key}.value")
        unit = entry.get("unit", "")
        if not isinstance(unit, str) or not isinstance(entry.get("description", ""), str):
            raise ScenarioError(file, key, "unit and description must be strings")
        if isinstance(value, str) and unit:
            raise ScenarioError(file, f"{key}.unit", f"a string value ({value!r}) takes no unit, got {unit!r}")
        refs = entry["parameters"]
        if not isinstance(refs, list) or len(refs) < 2:
            raise ScenarioError(file, f"{key}.parameters", f"expected a list of at least two "
                                                           f"'Component.parameter' names, got {refs!r}")
        members = []
        for j, text in enumerate(refs):
            if not isinstance(text, str) or text.count(".") < 1 or not all(text.split(".", 1)):
                raise ScenarioError(file, f"{key}.parameters[{j}]", f"expected 'Component.parameter', got {text!r}")
            comp, var = text.split(".", 1)
            ref = (comp, var)
            if ref in owner:
                raise ScenarioError(file, f"{key}.parameters[{j}]", f"{text} is already shared as {owner[ref]}")
            owner[ref] = name
            members.append(ref)
        out[name] = Shared(name, value, unit, tuple(members), (str(file), f"{key}.value"))
    return out


def chain_overrides(chain) -> tuple[dict, dict]:
    """The [shared] values of a scenario and its bases (the later file wins), and the file that
    set each: the `overrides` and `files` of apply_shared."""
    overrides: dict = {}
    files: dict = {}
    for doc in chain:
        table = doc.data.get("shared", {})
        if not isinstance(table, dict):
            raise ScenarioError(doc.file, "shared", f"expected a table of shared values, got {table!r}")
        for name, value in table.items():
            overrides[name], files[name] = value, doc.file
    return overrides, files


def _others(ref: tuple[str, str], s: Shared, components) -> str:
    """The members of `s` other than `ref` among these components, for a message."""
    return ", ".join(".".join(o) for o in s.members if o != ref and o[0] in components) or \
        "no other component in this run"


def refuse_apart(ref: tuple[str, str], s: Shared, components, source: tuple[str, str], by: str) -> None:
    """Raise the ScenarioError(source) for setting shared member `ref` apart while the run goes on
    (`by`: an event, Simulation.set)."""
    raise ScenarioError(*source, f"{'.'.join(ref)} is the shared {s.name} (also {_others(ref, s, components)}): "
                                 f"{by} cannot change it "
                                 "in one component")


def apply_shared(shared: dict[str, Shared], overrides: dict, files: dict, components, parameters: dict,
                 events: list[Event]) -> dict[tuple[str, str], Shared]:
    """Set every member of the components present (parameters: (comp, var) -> (value, source)),
    after the scenario's [shared] values (overrides, each set in files[name]); refuses a member
    set apart. Returns the members present, each with its quantity."""
    members: dict[tuple[str, str], Shared] = {}
    for name, value in overrides.items():
        file = files[name]
        if name not in shared:
            known = ", ".join(shared) or "none (the system declares no [shared] table)"
            raise ScenarioError(file, f"shared.{name}", f"not a shared parameter of the system; it has {known}")
        s = shared[name]
        shared = {**shared, name: Shared(s.name, _value(value, file, f"shared.{name}", like=s.value), s.unit,
                                         s.members, (str(file), f"shared.{name}"))}
    for s in shared.values():
        present = [m for m in s.members if m[0] in components]
        unit = f" {s.unit}" if s.unit else ""
        for m in present:
            if m in parameters and parameters[m][0] != s.value:
                v, (f, k) = parameters[m]
                raise ScenarioError(f, k, f"{'.'.join(m)} = {v!r}, but the system shares it with {_others(m, s, components)} as "
                                          f"{s.name} = {s.value!r}{unit} ({s.source[0]}: {s.source[1]}); "
                                          f"set `{s.name} = {v!r}` under [shared] to change it for all of them")
        for ev in events:
            if ev.target in present:
                refuse_apart(ev.target, s, components, ev.source, "an event")
        for m in present:
            parameters[m] = (s.value, s.source)
            members[m] = s
    return members
