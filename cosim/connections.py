"""Check that the FMUs fit their slots, and plan the data exchange.

Checked at load time, before anything runs: every referenced port exists; a
connection goes from an output to an input of the same type; declared units
agree (a port without a unit is accepted with a warning: third-party FMUs
often declare none); parameters and event targets are settable; value types
fit the variable types. All misfits of one FMU are reported together.
"""
from __future__ import annotations

from dataclasses import dataclass

from .components import Component
from .config import Connection, Scenario, ScenarioError

SETTABLE_AT_START = {"parameter", "input"}


@dataclass(frozen=True)
class Link:
    """Copy one output value into one input value every time the input's FMU steps."""

    dst_block: object    # IOBlock of the destination's inputs
    dst_index: int
    src_block: object    # IOBlock of the source's outputs
    src_index: int
    src_component: str


def _value_fits(var_type: str, value) -> bool:
    if var_type == "Real":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if var_type in ("Integer", "Enumeration"):
        return isinstance(value, int) and not isinstance(value, bool)
    if var_type == "Boolean":
        return isinstance(value, bool)
    return isinstance(value, str)


def check_fit(scenario: Scenario, components: dict[str, Component]) -> list[str]:
    """Warnings (unit-less connections); raises ScenarioError listing every misfit."""
    warnings: list[str] = []
    misfits: dict[str, list[str]] = {c: [] for c in components}

    def var(comp, name, role):
        v = components[comp].variables.get(name)
        if v is None:
            misfits[comp].append(f"missing {role} port {name!r}")
        return v

    for con in scenario.connections:
        dst = var(con.dst[0], con.dst[1], "input")
        src = var(con.src[0], con.src[1], "output")
        if dst is not None and dst.causality != "input":
            misfits[con.dst[0]].append(f"{con.dst[1]!r} is a {dst.causality}, not an input (connection {_txt(con)})")
        if src is not None and src.causality != "output":
            misfits[con.src[0]].append(f"{con.src[1]!r} is a {src.causality}, not an output (connection {_txt(con)})")
        if dst is None or src is None:
            continue
        if _norm_type(dst.type) != _norm_type(src.type):
            misfits[con.dst[0]].append(f"{con.dst[1]!r} is {dst.type} but {'.'.join(con.src)} is {src.type}")
        if dst.type == "String":
            misfits[con.dst[0]].append(f"{con.dst[1]!r}: String connections are not supported")
        if dst.unit and src.unit and dst.unit != src.unit:
            misfits[con.dst[0]].append(
                f"{con.dst[1]!r} has unit {dst.unit!r} but {'.'.join(con.src)} has unit {src.unit!r}")
        elif (dst.unit is None) != (src.unit is None) and dst.type == "Real":
            warnings.append(f"connection {_txt(con)}: only one side declares a unit "
                            f"({dst.unit or src.unit!r}); accepted")

    for (comp, name), (value, source) in scenario.parameters.items():
        v = var(comp, name, "parameter or input")
        if v is None:
            continue
        if v.causality not in SETTABLE_AT_START or v.variability == "constant":
            misfits[comp].append(f"{name!r} is a {v.variability} {v.causality}; it cannot be set "
                                 f"({source[0]}: {source[1]})")
        elif not _value_fits(v.type, value):
            raise ScenarioError(*source, f"{comp}.{name} is {v.type}; got {value!r}")

    connected = {c.dst for c in scenario.connections}
    for ev in scenario.events:
        comp, name = ev.target
        v = var(comp, name, "event target")
        if v is None:
            continue
        file, key = ev.source
        if (comp, name) in connected:
            raise ScenarioError(file, key, f"{comp}.{name} is connected; an event would be overwritten")
        if not (v.causality == "input" or (v.causality == "parameter" and v.variability == "tunable")):
            raise ScenarioError(file, key, f"{comp}.{name} is a {v.variability} {v.causality}; events can set "
                                           "inputs and tunable parameters only")
        if not _value_fits(v.type, ev.value):
            raise ScenarioError(file, key, f"{comp}.{name} is {v.type}; got {ev.value!r}")

    for r in scenario.record or []:
        comp, name = r.split(".", 1)
        var(comp, name, "recorded")

    bad = {c: m for c, m in misfits.items() if m}
    if bad:
        comp, msgs = next(iter(bad.items()))
        spec = scenario.components[comp]
        more = f" (and misfits in {', '.join(list(bad)[1:])})" if len(bad) > 1 else ""
        file, key = spec.source
        raise ScenarioError(file, key, f"FMU {spec.fmu.name} does not fit slot {comp}: "
                                       f"{'; '.join(msgs)}{more}")
    return warnings


def _norm_type(t: str) -> str:
    return "Integer" if t == "Enumeration" else t


def _txt(con: Connection) -> str:
    return f"{'.'.join(con.dst)} = {'.'.join(con.src)}"


def plan_links(scenario: Scenario, components: dict[str, Component]) -> dict[str, list[Link]]:
    """Per destination component: the copies to make before it steps."""
    links: dict[str, list[Link]] = {c: [] for c in components}
    for con in scenario.connections:
        dst_comp, src_comp = components[con.dst[0]], components[con.src[0]]
        t = _norm_type(dst_comp.variables[con.dst[1]].type)
        dst_block, src_block = dst_comp.inputs[t], src_comp.outputs[t]
        links[con.dst[0]].append(Link(dst_block, dst_block.index[con.dst[1]], src_block, src_block.index[con.src[1]],
                                      con.src[0]))
    return links
