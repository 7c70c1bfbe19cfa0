"""The master algorithm: fixed base step, a step multiple per component,
Gauss-Seidel or Jacobi coupling, causal across rates.

Time: base tick n is t_n = start + n h. A component with step multiple k steps
from t_n to t_n + k h at every tick n divisible by k; stop - start is a whole
number of every component's steps.

Visibility (what holds in both couplings): an output becomes visible at the
time it refers to. The outputs a component reads after its step from t_n to
t_n + k h are published (made visible to the other components and to the
recorder) at tick n + k, before anything steps there. A component stepping
from t therefore gets, for each input, the producer's last output at or before
t: sample-and-hold across rates, never a value from a producer's future.
* Jacobi: every due component takes its inputs from what is visible at t_n.
* Gauss-Seidel: due components step one after another in the system's order;
  a component also gets the fresh outputs (at t_n + k h) of the components
  before it that step over the same interval [t_n, t_n + k h], i.e. those
  with the same step multiple. Across different steps it is Jacobi.
Connected inputs are set (fmi2Set*) only when they may have changed, i.e.
after a component that feeds them published or stepped: FMI inputs keep their
value until set again.

Initialisation (FMI 2.0, 4.2.4): every component enters Initialization Mode;
the initial outputs are propagated along the connections, sweep after sweep,
until a whole sweep changes no visible value; then every component exits.
The result of a settled propagation does not depend on the components' order.

Results: row n holds the values visible at t_n.

End of a run: stop reached, an FMU error, an interrupt, or an FMU asking to
end the simulation (fmi2DoStep returns fmi2Discard and fmi2Terminated is
true, FMI 2.0, 4.2.3). The last is a normal end: the tick it happened in is
finished, and the run is complete up to the last base tick the terminating
component reached. Any other discard is an error.
"""
from __future__ import annotations

import math
import os
import shutil
import time as wallclock
from dataclasses import dataclass, field
from functools import reduce
from pathlib import Path

from .components import Component, FMUError, OutputArena, StepDiscarded
from .config import PATH_TYPE, Scenario, ScenarioError, resolve_paths
from .connections import check_fit, plan_links
from .manipulators import EventSchedule
from .observers import Recorder
from .pacing import Pacer
from .signals import StopFlag


@dataclass
class RunOutcome:
    complete: bool
    time_reached: float
    wall_time: float           # s, the stepping loop only
    setup_time: float          # s, loading, instantiation, initialisation
    simulated: float = 0.0     # s of simulated time
    error: FMUError | None = None
    interrupted: bool = False
    terminated: dict | None = None   # {"component", "time"}: an FMU asked to end the simulation
    warnings: list[str] = field(default_factory=list)

    @property
    def real_time_factor(self) -> float:
        return self.simulated / self.wall_time if self.wall_time > 0 else math.inf


class Master:
    """Loads the FMUs of a scenario, checks them against their slots, runs the scenario."""

    def __init__(self, scenario: Scenario, spool: Path | None = None):
        """`spool`: a directory where the recorder streams its table (cosim.spool), so that memory
        does not grow with the run's length; None holds the table in memory."""
        self.sc = scenario
        self.spool = spool
        self.pacer: Pacer | None = None   # with sc.realtime: the wall-clock pacing of the last run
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
        # file parameters: relative values made absolute against the file that set them
        scenario.parameters = resolve_paths(scenario.parameters, lambda comp, var: getattr(
            self.components[comp].variables.get(var), "declared_type", None) == PATH_TYPE)
        self.multiples = self._step_multiples()
        self.columns = self._recorded_columns()
        self._check_table_size()
        self._setup_time = wallclock.perf_counter() - t0
        self._ready = False

    def _step_multiples(self) -> dict[str, int]:
        sc = self.sc
        multiples = {name: sc.step_multiple(name) for name in self.components}
        for name, k in multiples.items():
            if sc.n_steps % k:
                spec = sc.components[name]
                raise ScenarioError(sc.path, f"components.{name}.step",
                                    f"stop - start = {sc.stop - sc.start:g} s is not a whole number of "
                                    f"{name}'s steps of {spec.step} s")
        period = self.period = reduce(math.lcm, multiples.values(), 1)
        if period > 1_000_000:
            raise ScenarioError(sc.path, "components", f"step multiples {multiples} repeat only every "
                                                         f"{period} base steps; choose commensurate steps")
        return multiples

    def _check_table_size(self) -> None:
        """Refuse a run whose table would not fit: in memory (more than half the free memory)
        or, spooled, on disk (the spool and the CSV, ~24 characters a value, in the free space)."""
        sc = self.sc
        rows = sc.n_steps // sc.record_every + 1
        need = rows * (len(self.columns) + 1) * 8
        try:
            if self.spool is None:
                free = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES") // 2
                where = "half the free memory"
            else:
                need = need // 8 * (8 + 24)
                free = shutil.disk_usage(self.spool).free
                where = f"the free space in {self.spool}"
        except (ValueError, OSError):
            return
        if need > free:
            raise ScenarioError(sc.path, "scenario.stop",
                                f"{rows} rows of {len(self.columns)} recorded variables would need "
                                f"{need / 2**30:.3g} GiB, more than {where} ({free / 2**30:.3g} GiB); "
                                "record fewer variables (record), fewer rows (record_every) or a shorter run")

    def _recorded_columns(self) -> list[tuple[str, str]]:
        if self.sc.record is not None:
            return [(c, v) for c, v in (r.split(".", 1) for r in self.sc.record)]
        return [(c, v.name) for c, comp in self.components.items() for v in comp.variables.values()
                if v.causality == "output" and v.type in ("Real", "Integer", "Boolean", "Enumeration", "String")]

    # -- set-up -----------------------------------------------------------------------
    def initialize(self) -> None:
        sc, comps = self.sc, self.components
        t0 = wallclock.perf_counter()
        for c in comps.values():
            c.instantiate()
            c.setup_experiment(sc.start, sc.stop)
        for (cname, var), (value, _) in sc.parameters.items():
            comps[cname].set_value(var, value)
        self._prepare_io()
        for c in comps.values():
            c.enter_initialization()
        self._propagate_initial_values()
        for _name, c in comps.items():
            c.exit_initialization()
        for c in comps.values():      # an FMU may still change its outputs on leaving initialisation
            c.pull_outputs(sc.start)
            c.publish()
        self._setup_time += wallclock.perf_counter() - t0
        self._ready = True

    def _prepare_io(self) -> None:
        sc, comps = self.sc, self.components
        inputs: dict[str, list[str]] = {c: [] for c in comps}
        fetched: dict[str, list[str]] = {c: [] for c in comps}
        for con in sc.connections:
            inputs[con.dst[0]].append(con.dst[1])
            if con.src[1] not in fetched[con.src[0]]:
                fetched[con.src[0]].append(con.src[1])
        for cname, var in self.columns:
            if var not in fetched[cname]:
                fetched[cname].append(var)
        counts: dict[str, int] = {}
        for name, c in comps.items():
            # in value-reference order: an FMU that declares its inputs (outputs) together
            # then gets one run of references per call, which ours read with one slice
            def vr(var: str, c: Component = c) -> int:
                return c.variables[var].vr
            for names in (inputs[name], fetched[name]):
                names.sort(key=vr)
            for t, sel in c.by_type(fetched[name]).items():
                counts[t] = counts.get(t, 0) + len(sel)
        self.arena = OutputArena(counts)
        for name, c in comps.items():
            c.prepare_io(inputs[name], fetched[name], self.arena)
        self.links = plan_links(sc, comps)
        self._copies = {name: [(l.dst_block.values, l.dst_index,
                                l.src_block.values if self._is_fresh(l, name) else l.src_block.published_values,
                                l.src_index) for l in self.links[name]] for name in comps}
        self._init_copies = {name: [(l.dst_block.values, l.dst_index, l.src_block.published_values, l.src_index)
                                    for l in self.links[name]] for name in comps}

    def _propagate_initial_values(self) -> None:
        """Set inputs from the visible initial outputs and read the outputs again, sweep after
        sweep, until a sweep changes nothing. An acyclic system settles in at most one sweep
        per component plus one that confirms it."""
        comps = self.components
        for c in comps.values():
            c.pull_outputs(self.sc.start)
            c.publish()
        limit = len(comps) + 1
        for sweep in range(limit):
            before = self.arena.snapshot()
            for name, c in comps.items():
                _copy(self._init_copies[name])
                c.push_inputs(self.sc.start)
                c.pull_outputs(self.sc.start)
                c.publish()
            if self.arena.snapshot() == before:
                self.init_sweeps = sweep + 1
                return
        self.init_sweeps = limit
        self.warnings.append(f"initial values still changed after {limit} propagation sweeps (an algebraic "
                             "loop through the initial outputs?); the simulation starts from the last sweep")

    # -- the loop -----------------------------------------------------------------------
    # One run is start(), then advance() as often as wanted, which steps base ticks until a
    # given tick (the whole run in one call, or one tick per call: the same operations in the
    # same order, so the same numbers), then finish(). Between two calls the master rests at a
    # tick boundary n: every value visible at t_n is published and row n (if n is a recorded
    # row) is recorded; nothing has stepped from t_n yet, so a value set on an FMU now (an
    # event, cosim.simulation.Simulation.set) reaches every component that steps from t_n on.
    def run(self, progress=None, stop=None) -> tuple[RunOutcome, Recorder]:
        """Step from start to stop. An FMU error, or `stop` becoming true (cosim.signals.StopFlag),
        ends the run early at a step boundary; what was recorded is kept."""
        self.start(progress=progress, stop=stop)
        self.advance(self.sc.n_steps)
        return self.finish()

    def start(self, progress=None, stop=None) -> None:
        """Initialise if not yet done, and rest at tick 0 with row 0 recorded."""
        if not self._ready:
            self.initialize()
        sc = self.sc
        self.recorder = Recorder(self.arena, self.components, self.columns, sc.start, sc.step, sc.n_steps,
                                 sc.record_every, spool=self.spool, label=sc.name)
        self.events = EventSchedule(sc.events, sc.start, sc.step)
        self._sched = self._schedule()
        self._stop = stop if stop is not None else StopFlag()     # never set: runs to the end
        self._progress = progress
        # stale[i]: component i's inputs may differ from what it was last given
        self._stale = [True] * len(self.components)
        self.outcome = RunOutcome(False, sc.start, 0.0, self._setup_time, warnings=list(self.warnings))
        self.pacer = Pacer(sc.step, sc.n_steps, sc.rtf) if sc.realtime else None
        self.tick = 0            # the tick the master rests at: t = start + tick * step
        self.stepping = False    # inside advance()
        self.ended = False
        self._stopper: Component | None = None     # the component that asked to end the simulation
        self.recorder.sample()   # row 0: the values after initialisation
        if self.pacer is not None:
            self.pacer.start()

    def advance(self, n_end: int) -> bool:
        """Step the ticks from self.tick up to n_end (at most the last); True while the run goes
        on, False once it has ended (complete, an FMU error, an interrupt: self.outcome says which)."""
        if self.ended:
            return False
        t_wall = wallclock.perf_counter()
        sc = self.sc
        start, h, n_steps, every = sc.start, sc.step, sc.n_steps, sc.record_every
        n0 = self.tick
        n_end = max(n0, min(n_end, n_steps))
        schedule, stale, recorder, events = self._sched, self._stale, self.recorder, self.events
        period = len(schedule)
        jacobi = sc.coupling == "jacobi"
        stop, pacer, progress, comps = self._stop, self.pacer, self._progress, self.components
        event_ticks = events.by_tick
        outcome = self.outcome
        n = n0
        due: tuple = ()
        self.stepping = True     # a stop signal now waits for the tick boundary (cosim.simulation)
        try:
            for n in range(n0, n_end):
                t = start + n * h
                due = schedule[n % period]
                if stop.signum:
                    raise KeyboardInterrupt
                if pacer is not None:
                    pacer.wait(n)
                if n in event_ticks:
                    events.apply(n, t, comps)   # events set unconnected inputs only (connections.check_fit)
                if jacobi:
                    for c, copies, dt, i, _fed, _fed_fresh in due:
                        if stale[i]:
                            _copy(copies)
                            c.push_inputs(t)
                            stale[i] = False
                        c.do_step(t, dt)
                    for c, _copies, dt, _i, _fed, _fed_fresh in due:
                        c.pull_outputs(t + dt)
                else:
                    for c, copies, dt, i, _fed, fed_fresh in due:
                        if stale[i]:
                            _copy(copies)
                            c.push_inputs(t)
                            stale[i] = False
                        c.do_step(t, dt)
                        c.pull_outputs(t + dt)
                        for j in fed_fresh:
                            stale[j] = True
                if progress is not None and n % 1000 == 999:
                    progress(1000)
                # tick n + 1: the components whose steps end there publish, then its row
                n1 = n + 1
                for c, _copies, _dt, _i, fed, _fed_fresh in schedule[n1 % period]:
                    c.publish()
                    for j in fed:
                        stale[j] = True
                if n1 % every == 0:
                    recorder.sample()
            else:
                n = n_end
            if n == n_steps:
                outcome.complete = self.ended = True
        except StepDiscarded as e:
            self.ended = True
            if e.terminated:
                try:
                    n, self._stopper = self._finish_terminated_tick(e, n, due), self.components[e.component]
                    outcome.complete = True
                    outcome.terminated = {"component": e.component, "time": start + n * h,
                                          "last_successful_time": e.last_time}
                except FMUError as e2:
                    outcome.error = e2
            else:
                outcome.error = e
        except FMUError as e:
            self.ended = True
            outcome.error = e
        except KeyboardInterrupt:
            self.ended = True
            outcome.interrupted = True
        finally:
            self.stepping = False
            if self.ended and pacer is not None:
                pacer.release()
        self.tick = n
        if self.ended and outcome.terminated is not None and n % every == 0 and recorder.rows == n // every:
            for c in self._ending_at(n, self._stopper):   # the row at the end time
                c.publish()
            recorder.sample()
        outcome.time_reached = start + n * h   # every component has stepped at least this far
        outcome.simulated = outcome.time_reached - start
        outcome.wall_time += wallclock.perf_counter() - t_wall
        return not self.ended

    def finish(self) -> tuple[RunOutcome, Recorder]:
        """The outcome and the recorder of the run (ended or not)."""
        if self._progress is not None:
            self._progress(None)
            self._progress = None
        return self.outcome, self.recorder

    def _finish_terminated_tick(self, e: StepDiscarded, n: int, due: tuple) -> int:
        """A component asked to end the simulation during tick n: the other due components finish
        their steps from t_n; the run ends at t_{n+1} if the terminating component got that far
        (its outputs are then read at its last successful time), else at t_n. Returns the end tick."""
        sc, h = self.sc, self.sc.step
        t = sc.start + n * h
        stopper = self.components[e.component]
        reached = e.last_time is not None and e.last_time >= t + h - 1e-9 * max(1.0, abs(t))
        after = False                     # due components after the stopper have not stepped yet
        for c, copies, dt, _i, _fed, _fed_fresh in due:
            if c is stopper:
                after = True
                if reached:
                    assert e.last_time is not None   # reached implies it
                    c.pull_outputs(e.last_time)
                continue
            if after:
                _copy(copies)
                c.push_inputs(t)
                c.do_step(t, dt)
            c.pull_outputs(t + dt)
        return n + 1 if reached else n

    def _ending_at(self, n: int, stopper: Component | None = None) -> list[Component]:
        """The components whose last step ends at tick n (n > 0), and one that ended the run there."""
        if n == 0:
            return []
        return [c for name, c in self.components.items() if n % self.multiples[name] == 0 or c is stopper]

    def _schedule(self) -> list[tuple]:
        """Due components for each tick modulo the least common multiple of the step multiples:
        (component, copies, step, index, indices of the components its published outputs feed,
        indices of those that take its fresh outputs in Gauss-Seidel)."""
        multiples, period = self.multiples, self.period
        index = {name: i for i, name in enumerate(self.components)}
        fed = {name: tuple(sorted({index[con.dst[0]] for con in self.sc.connections if con.src[0] == name}))
               for name in self.components}
        fresh = {name: tuple(sorted({index[l.src_component] for l in links if self._is_fresh(l, name)}))
                 for name, links in self.links.items()}
        fed_fresh = {name: tuple(j for j, consumer in enumerate(self.components) if index[name] in fresh[consumer])
                     for name in self.components}
        return [tuple((self.components[name], self._copies[name], k * self.sc.step, index[name], fed[name],
                       fed_fresh[name])
                      for name, k in multiples.items() if r % k == 0) for r in range(period)]

    def _is_fresh(self, link, consumer: str) -> bool:
        """Gauss-Seidel: the consumer takes the producer's output of this very step (same interval,
        producer first in the order) instead of the visible one."""
        order = list(self.components)
        return (self.sc.coupling == "gauss-seidel" and self.multiples[link.src_component] == self.multiples[consumer]
                and order.index(link.src_component) < order.index(consumer))

    def close(self, fatal_component: str | None = None) -> None:
        if self.pacer is not None:
            self.pacer.release()          # a paced run closed before its end
        for name, c in self.components.items():
            c.terminate_and_free(fatal=(name == fatal_component))


def _copy(copies) -> None:
    for dst, i, src, j in copies:
        dst[i] = src[j]
