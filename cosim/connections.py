"""Check that the FMUs fit their slots, and plan the data exchange.

Checked at load time, before anything runs: every referenced port exists; a
connection goes from an output to an input of the same type; declared units
agree (a port without a unit is accepted with a warning: third-party FMUs
often declare none); parameters and event targets are settable; value types
fit the variable types. All misfits of one FMU are reported together.
"""
from __future__ import annotations

from dataclasses import dataclass

from .components import Component, IOBlock, Variable
from .config import Connection, Scenario, ScenarioError

SETTABLE_AT_START = {"parameter", "input"}


@dataclass(frozen=True)
class Link:
    """Copy one output value into one input value every time the input's FMU steps."""

    dst_block: IOBlock   # the destination's inputs
    dst_index: int
    src_block: IOBlock   # the source's outputs
    src_index: int
    src_component: str


INT32 = (-2**31, 2**31 - 1)      # fmi2Integer is a C int


def value_fits(var_type: str, value) -> bool:
    if var_type == "Real":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if var_type in ("Integer", "Enumeration"):
        return isinstance(value, int) and not isinstance(value, bool) and INT32[0] <= value <= INT32[1]
    if var_type == "Boolean":
        return isinstance(value, bool)
    return isinstance(value, str)


def _expected(var_type: str) -> str:
    return {"Real": "a number", "Integer": f"an integer in [{INT32[0]}, {INT32[1]}]",
            "Enumeration": f"an integer in [{INT32[0]}, {INT32[1]}]", "Boolean": "true or false"}.get(var_type,
                                                                                                   "a string")


def check_fit(scenario: Scenario, components: dict[str, Component]) -> list[str]:
    """Warnings (unit-less connections); raises ScenarioError for the first misfit.

    A port missing from an FMU that the system file put in its slot is blamed on
    the file and key that name the port (a typo there); if the scenario swapped
    the FMU in, on the swap (the FMU does not fit), listing every misfit of it."""
    warnings: list[str] = list(scenario.warnings)
    misfits: dict[str, list[tuple[str, tuple[str, str]]]] = {c: [] for c in components}

    def misfit(comp, text, source):
        misfits[comp].append((text, source))

    def var(comp, name, role, source):
        v = components[comp].variables.get(name)
        if v is None:
            misfit(comp, f"missing {role} port {name!r}", source)
        return v

    for con in scenario.connections:
        dst = var(con.dst[0], con.dst[1], "input", con.source)
        src = var(con.src[0], con.src[1], "output", con.source)
        if dst is not None and dst.causality != "input":
            misfit(con.dst[0], f"{con.dst[1]!r} is a {dst.causality}, not an input (connection {_txt(con)})",
                   con.source)
        if src is not None and src.causality != "output":
            misfit(con.src[0], f"{con.src[1]!r} is a {src.causality}, not an output (connection {_txt(con)})",
                   con.source)
        if dst is None or src is None:
            continue
        if exchange_type(dst.type) != exchange_type(src.type):
            misfit(con.dst[0], f"{con.dst[1]!r} is {dst.type} but {'.'.join(con.src)} is {src.type}", con.source)
        if dst.type == "String":
            misfit(con.dst[0], f"{con.dst[1]!r}: String connections are not supported", con.source)
        if dst.unit and src.unit and dst.unit != src.unit:
            misfit(con.dst[0], f"{con.dst[1]!r} has unit {dst.unit!r} but {'.'.join(con.src)} has unit "
                               f"{src.unit!r}", con.source)
        elif (dst.unit is None) != (src.unit is None) and dst.type == "Real":
            warnings.append(f"connection {_txt(con)}: only one side declares a unit "
                            f"({dst.unit or src.unit!r}); accepted")

    connected = {c.dst: c for c in scenario.connections}
    for (comp, name), (value, source) in scenario.parameters.items():
        v = var(comp, name, "parameter or input", source)
        if v is None:
            continue
        if v.causality not in SETTABLE_AT_START or v.variability == "constant":
            misfit(comp, f"{name!r} is a {v.variability} {v.causality}; it cannot be set ({source[0]}: "
                         f"{source[1]})", source)
        elif not value_fits(v.type, value):
            raise ScenarioError(*source, f"{comp}.{name} is {v.type}; expected {_expected(v.type)}, got {value!r}")
        elif (comp, name) in connected:
            con = connected[(comp, name)]
            raise ScenarioError(*source, f"{comp}.{name} is connected ({con.source[0]}: {con.source[1]}); "
                                         "the connection would overwrite this value")

    for ev in scenario.events:
        v = var(*ev.target, "event target", ev.source)
        if v is not None:
            check_settable(v, ev.target, ev.value, connected, ev.source)

    for j, r in enumerate(scenario.record or []):
        comp, name = r.split(".", 1)
        var(comp, name, "recorded", (scenario.file_of("scenario.record"), f"scenario.record[{j}]"))
    for role, r in scenario.metrics.items():
        comp, name = r.split(".", 1)
        var(comp, name, "metric's", (scenario.file_of(f"metrics.{role}"), f"metrics.{role}"))

    bad = {c: m for c, m in misfits.items() if m}
    if bad:
        comp, msgs = next(iter(bad.items()))
        spec = scenario.components[comp]
        swapped = spec.source[0] == str(scenario.path)
        more = f" (and misfits in {', '.join(list(bad)[1:])})" if len(bad) > 1 else ""
        if swapped or len({src for _, src in msgs}) > 1 and all(src[0] != str(scenario.path) for _, src in msgs):
            file, key = spec.source
            raise ScenarioError(file, key, f"FMU {spec.fmu.name} does not fit slot {comp}: "
                                           f"{'; '.join(t for t, _ in msgs)}{more}")
        text, (file, key) = msgs[0]
        raise ScenarioError(file, key, f"{comp} ({spec.fmu.name}): {text}")
    return warnings


def check_settable(v: Variable, ref: tuple[str, str], value, connected: dict, source: tuple[str, str],
                   by: tuple[str, str] = ("an event", "events")) -> None:
    """What may be set while a run goes on (a scenario event, cosim.simulation.Simulation.set):
    an input that no connection feeds, or a tunable parameter, to a value of its type.
    Raises ScenarioError(source) naming the port; `by`: what sets it, as one and as many."""
    comp, name = ref
    file, key = source
    if ref in connected:
        raise ScenarioError(file, key, f"{comp}.{name} is connected; {by[0]} would be overwritten")
    if not (v.causality == "input" or (v.causality == "parameter" and v.variability == "tunable")):
        raise ScenarioError(file, key, f"{comp}.{name} is a {v.variability} {v.causality}; {by[1]} can set "
                                       "inputs and tunable parameters only")
    if not value_fits(v.type, value):
        raise ScenarioError(file, key, f"{comp}.{name} is {v.type}; expected {_expected(v.type)}, got {value!r}")


def exchange_type(t: str) -> str:
    return "Integer" if t == "Enumeration" else t


def _txt(con: Connection) -> str:
    return f"{'.'.join(con.dst)} = {'.'.join(con.src)}"


def plan_links(scenario: Scenario, components: dict[str, Component]) -> dict[str, list[Link]]:
    """Per destination component: the copies to make before it steps."""
    links: dict[str, list[Link]] = {c: [] for c in components}
    for con in scenario.connections:
        dst_comp, src_comp = components[con.dst[0]], components[con.src[0]]
        t = exchange_type(dst_comp.variables[con.dst[1]].type)
        dst_block, src_block = dst_comp.inputs[t], src_comp.outputs[t]
        links[con.dst[0]].append(Link(dst_block, dst_block.index[con.dst[1]], src_block, src_block.index[con.src[1]],
                                      con.src[0]))
    return links
