"""The master algorithm: fixed base step, a step multiple per component,
Gauss-Seidel or Jacobi coupling.

At base tick n (time t_n = start + n h) every component whose multiple k
divides n steps from t_n to t_n + k h; its inputs are held over the step.
* Gauss-Seidel: due components step one after another in the system's order;
  each takes its inputs from the newest outputs, including those of components
  that already stepped this tick (put sensors and controllers before the plant).
* Jacobi: all due components take their inputs from the outputs at t_n, then
  all step.
Connected inputs are set (fmi2Set*) only when they may have changed, i.e. after
a component that feeds them has stepped: FMI inputs keep their value until set
again. A 1 ms arm fed by 2 ms controllers is set every other tick.
Initialisation: the components leave initialisation mode one by one in
`init_order` (default: the reverse of the step order), each after its
inputs were set from the outputs known so far, so the plant's initial state
reaches the controllers before they compute their first outputs.
"""
from __future__ import annotations

import collections
import math
import time as wallclock
from dataclasses import dataclass, field
from functools import reduce

from .components import Component, FMUError, OutputArena
from .config import Scenario, ScenarioError
from .connections import check_fit, plan_links
from .manipulators import EventSchedule
from .observers import Recorder


@dataclass
class RunOutcome:
    complete: bool
    time_reached: float
    wall_time: float           # s, the stepping loop only
    setup_time: float          # s, loading, instantiation, initialisation
    simulated: float = 0.0     # s of simulated time
    error: FMUError | None = None
    interrupted: bool = False
    warnings: list[str] = field(default_factory=list)

    @property
    def real_time_factor(self) -> float:
        return self.simulated / self.wall_time if self.wall_time > 0 else math.inf


class Master:
    """Loads the FMUs of a scenario, checks them against their slots, runs the scenario."""

    def __init__(self, scenario: Scenario):
        self.sc = scenario
        t0 = wallclock.perf_counter()
        self.components: dict[str, Component] = {}
        for name, spec in scenario.components.items():
            if not spec.fmu.is_file():
                raise ScenarioError(*spec.source, f"FMU file not found: {spec.fmu}")
            try:
                self.components[name] = Component(name, spec.fmu)
            except Exception as e:
                raise ScenarioError(*spec.source, f"cannot read {spec.fmu.name}: {e}") from None
        self.warnings = check_fit(scenario, self.components)
        self.columns = self._recorded_columns()
        self._setup_time = wallclock.perf_counter() - t0
        self._ready = False

    def _recorded_columns(self) -> list[tuple[str, str]]:
        if self.sc.record is not None:
            return [tuple(r.split(".", 1)) for r in self.sc.record]
        return [(c, v.name) for c, comp in self.components.items() for v in comp.variables.values()
                if v.causality == "output" and v.type in ("Real", "Integer", "Boolean", "Enumeration")]

    # -- set-up -----------------------------------------------------------------------
    def initialize(self) -> None:
        sc, comps = self.sc, self.components
        t0 = wallclock.perf_counter()
        for c in comps.values():
            c.instantiate()
            c.setup_experiment(sc.start, sc.stop)
        for (cname, var), (value, _) in sc.parameters.items():
            comps[cname].set_value(var, value)
        inputs = {c: [] for c in comps}
        fetched = {c: [] for c in comps}
        for con in sc.connections:
            inputs[con.dst[0]].append(con.dst[1])
            if con.src[1] not in fetched[con.src[0]]:
                fetched[con.src[0]].append(con.src[1])
        for cname, var in self.columns:
            if var not in fetched[cname]:
                fetched[cname].append(var)
        counts = collections.Counter()
        for name, c in comps.items():
            # in value-reference order: an FMU that declares its inputs (outputs) together
            # then gets one run of references per call, which ours read with one slice
            for names in (inputs[name], fetched[name]):
                names.sort(key=lambda var, c=c: c.variables[var].vr)
            counts.update({t: len(sel) for t, sel in c.by_type(fetched[name]).items()})
        self.arena = OutputArena(counts)
        for name, c in comps.items():
            c.prepare_io(inputs[name], fetched[name], self.arena)
        self.links = plan_links(sc, comps)
        self._copies = {name: _copy_list(self.links[name]) for name in comps}

        for c in comps.values():
            c.enter_initialization()
        for name in sc.init_order:
            c = comps[name]
            _copy(self._copies[name])
            c.push_inputs(sc.start)
            c.exit_initialization()
            c.pull_outputs(sc.start)
        self._setup_time += wallclock.perf_counter() - t0
        self._ready = True

    # -- the loop -----------------------------------------------------------------------
    def run(self, progress=None) -> tuple[RunOutcome, Recorder]:
        """Step from start to stop. An FMU error ends the run early; what was recorded is kept."""
        if not self._ready:
            self.initialize()
        sc = self.sc
        h, n_steps = sc.step, sc.n_steps
        recorder = Recorder(self.arena, self.components, self.columns, sc.start, h, n_steps, sc.record_every)
        recorder.sample()
        events = EventSchedule(sc.events, sc.start, h)
        self.events = events
        schedule = self._schedule()
        period = len(schedule)
        jacobi = sc.coupling == "jacobi"
        every = sc.record_every
        event_ticks = set(events.ticks)
        comps = self.components
        # stale[i]: component i's inputs may differ from what it was last given
        stale = [True] * len(comps)

        outcome = RunOutcome(False, sc.start, 0.0, self._setup_time, warnings=list(self.warnings))
        t_wall = wallclock.perf_counter()
        n = 0
        try:
            for n in range(n_steps):
                t = sc.start + n * h
                if n in event_ticks:
                    events.apply(n, t, comps)   # events set unconnected inputs only (connections.check_fit)
                due = schedule[n % period]
                if jacobi:
                    pushing = [stale[i] for _, _, _, i, _ in due]
                    for (c, copies, dt, i, fed), push in zip(due, pushing):
                        if push:
                            _copy(copies)
                    for (c, copies, dt, i, fed), push in zip(due, pushing):
                        if push:
                            c.push_inputs(t)
                            stale[i] = False
                        c.do_step(t, dt)
                    for c, copies, dt, i, fed in due:
                        c.pull_outputs(t + dt)
                        for j in fed:
                            stale[j] = True
                else:
                    for c, copies, dt, i, fed in due:
                        if stale[i]:
                            _copy(copies)
                            c.push_inputs(t)
                            stale[i] = False
                        c.do_step(t, dt)
                        c.pull_outputs(t + dt)
                        for j in fed:
                            stale[j] = True
                if (n + 1) % every == 0:
                    recorder.sample()
                if progress is not None and n % 1000 == 999:
                    progress(1000)
            else:
                n = n_steps
            outcome.complete = True
        except FMUError as e:
            outcome.error = e
        except KeyboardInterrupt:
            outcome.interrupted = True
        outcome.wall_time = wallclock.perf_counter() - t_wall
        outcome.time_reached = sc.start + n * h   # every component has stepped at least this far
        outcome.simulated = outcome.time_reached - sc.start
        if progress is not None:
            progress(None)
        return outcome, recorder

    def _schedule(self) -> list[tuple]:
        """Due components for each tick modulo the least common multiple of the step multiples:
        (component, copies, step, index, indices of the components its outputs feed)."""
        multiples = {name: self.sc.step_multiple(name) for name in self.components}
        period = reduce(math.lcm, multiples.values(), 1)
        if period > 1_000_000:
            raise ScenarioError(self.sc.path, "components", f"step multiples {multiples} repeat only every "
                                                              f"{period} base steps; choose commensurate steps")
        index = {name: i for i, name in enumerate(self.components)}
        fed = {name: tuple(sorted({index[con.dst[0]] for con in self.sc.connections if con.src[0] == name}))
               for name in self.components}
        return [tuple((self.components[name], self._copies[name], k * self.sc.step, index[name], fed[name])
                      for name, k in multiples.items() if r % k == 0) for r in range(period)]

    def close(self, fatal_component: str | None = None) -> None:
        for name, c in self.components.items():
            c.terminate_and_free(fatal=(name == fatal_component))


def _copy_list(links) -> list[tuple]:
    return [(l.dst_block.values, l.dst_index, l.src_block.values, l.src_index) for l in links]


def _copy(copies) -> None:
    for dst, i, src, j in copies:
        dst[i] = src[j]
