"""A co-simulation driven from Python: build, initialise, step, probe, change, save.

A Simulation is the master of cosim.execution run one tick range at a time:
`cosim run` (cosim.runner.run_scenario) is a Simulation run to its end in one
call and saved, so a scenario stepped here gives the very numbers `cosim run`
writes. Between two calls the simulation rests at a communication point t_n
(see cosim.execution): `get` reads what is visible at t_n (row n of the
results), `set` changes an input or a tunable parameter before anything steps
from t_n, so it takes effect in the next step of its component, as a scenario
event at t_n would.

What `set` accepts is what a scenario event may set (cosim.connections
.check_settable): an input that no connection feeds, or a tunable parameter,
not a member of a shared quantity (cosim.shared), with a value of its type;
anything else is refused with a ScenarioError naming `Simulation.set` and the
port. Start values of any parameter belong in the scenario.

Ctrl-C (SIGINT) never interrupts an FMU call (cosim.signals): while the
simulation steps, it ends the run at the next tick boundary, which `step` then
reports as KeyboardInterrupt with what was computed kept; between steps it
raises KeyboardInterrupt at once, as Python does. (Installed from initialize()
to close() in the main thread, unless the script has its own SIGINT handler.)

Life cycle: loaded (the FMUs read and checked against their slots), then
initialised (instantiated, parameters set, initial values settled, row 0),
then stepping, then ended (complete, an FMU error, an interrupt, or an FMU
asking to end the simulation). `close()` frees the FMUs; as a context manager
it does so on leaving the block, on error too.
"""
from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import results_dir
from .builder import ScenarioBuilder
from .components import Component, FMUError
from .config import Event, Scenario, ScenarioError, load_scenario
from .connections import check_settable, exchange_type, value_fits
from .execution import Master, RunOutcome
from .observers import SpooledResult
from .shared import refuse_apart
from .signals import StopFlag

if TYPE_CHECKING:
    import pandas

Value = bool | int | float | str
Progress = Callable[[int | None], None]     # called with 1000 every 1000 steps, None at the end
SET = ("a value from Simulation.set", "Simulation.set")     # what sets a value, for check_settable's messages


class Simulation:
    """One run of a scenario, stepped from Python.

    Parameters
    ----------
    scenario : str, Path, Scenario or ScenarioBuilder
        A scenario file, the name of a shipped scenario (``"free"``), a loaded
        Scenario (cosim.config.load_scenario) or a builder (built here).
    spool : Path, optional
        Stream the results table to disk in this folder (cosim.spool) instead of
        holding it in memory: for runs whose table would not fit.

    Raises
    ------
    cosim.config.ScenarioError
        Bad input: the scenario, or an FMU that does not fit its slot; the message
        names the file (or builder) and the key.

    Examples
    --------
    >>> with Simulation("free") as sim:
    ...     sim.initialize()
    ...     while sim.time < 1.0:
    ...         sim.step()
    ...     sim.get("Arm.phi1")
    """

    def __init__(self, scenario: str | Path | Scenario | ScenarioBuilder, *, spool: Path | None = None):
        if isinstance(scenario, ScenarioBuilder):
            scenario = scenario.build()
        elif not isinstance(scenario, Scenario):
            scenario = load_scenario(scenario)
        self.scenario: Scenario = scenario
        self._master = Master(scenario, spool)
        self._stop: StopFlag | None = None
        self._progress: Progress | None = None
        self._sigint_installed = False
        self._started = False
        self._closed = False
        self._live = False                    # initialised and not closed: the FMUs may be called
        self._fatal: str | None = None        # a component that returned fmi2Fatal (not freed)
        self._probes: dict[str, Callable[[], Value]] = {}     # name -> reads its visible value
        self._targets: dict[str, tuple[Component, str, str]] = {}   # name -> (component, variable, type)

    # -- life cycle ------------------------------------------------------------------
    def initialize(self) -> None:
        """Instantiate the FMUs, set the scenario's parameters, settle the initial values
        (FMI 2.0 Initialization Mode) and record row 0 at the start time.

        Raises
        ------
        cosim.config.ScenarioError
            An FMU refused what the scenario gave it (naming the scenario key).
        """
        if self._started:
            raise RuntimeError("Simulation.initialize: already initialised")
        self._check_open("initialize")
        from .runner import initialisation_error
        try:
            self._master.initialize()
        except FMUError as e:
            self._fatal = e.component if e.status == "fatal" else None
            raise initialisation_error(self.scenario, e) from None
        self._master.start(progress=self._progress, stop=self._stop)
        self._started = self._live = True
        self._guard_sigint()

    def _guard_sigint(self) -> None:
        """Route SIGINT to _on_sigint while the simulation is open (main thread, Python's own
        handler in place only)."""
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
            signal.signal(signal.SIGINT, self._on_sigint)
            self._sigint_installed = True

    def _on_sigint(self, signum: int, frame: object) -> None:
        master = self._master
        if master.stepping and not master._stop.signum:
            master._stop.signum = signum      # the loop ends the run at the next tick boundary
        else:
            raise KeyboardInterrupt

    def close(self) -> None:
        """Terminate and free the FMUs (once; the results stay readable)."""
        if not self._closed:
            self._closed, self._live = True, False
            self._probes.clear()              # their FMU calls would reach freed instances
            self._targets.clear()
            if self._sigint_installed and signal.getsignal(signal.SIGINT) == self._on_sigint:
                signal.signal(signal.SIGINT, signal.default_int_handler)
            self._sigint_installed = False
            err = self._master.outcome.error if self._started else None
            fatal = err.component if err is not None and err.status == "fatal" else self._fatal
            self._master.close(fatal_component=fatal)

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check_open(self, what: str) -> None:
        if self._closed:
            raise RuntimeError(f"Simulation.{what}: the simulation is closed (its FMUs are freed)")

    # -- stepping --------------------------------------------------------------------
    @property
    def started(self) -> bool:
        """True once initialize() has succeeded."""
        return self._started

    @property
    def master(self) -> Master:
        """The cosim.execution.Master underneath (its components, schedule, recorder)."""
        return self._master

    @property
    def time(self) -> float:
        """The communication point the simulation rests at, s."""
        sc = self.scenario
        return sc.start + self._master.tick * sc.step if self._started else sc.start

    @property
    def tick(self) -> int:
        """Base steps taken: time = start + tick * step."""
        return self._master.tick if self._started else 0

    @property
    def done(self) -> bool:
        """True once the run has ended (complete, failed, interrupted or terminated by an FMU)."""
        return self._started and self._master.ended

    @property
    def outcome(self) -> RunOutcome:
        """How the run went so far (cosim.execution.RunOutcome)."""
        self._require_run("outcome")
        return self._master.outcome

    def step(self, n: int = 1) -> bool:
        """Advance `n` base steps (fewer at the stop time).

        Returns
        -------
        bool
            True while the run goes on, False once it has ended normally (stop reached,
            or an FMU asked to end the simulation).

        Raises
        ------
        cosim.components.FMUError
            An FMU failed; what was computed up to there is kept (``results()``, ``save()``).
        KeyboardInterrupt
            The run was interrupted (Ctrl-C, or the `stop` flag given to ``run``).
        """
        if not self._live:
            self._check_open("step")
            self.initialize()
        m = self._master
        if m.advance(m.tick + n):
            return True
        return self._ended()

    def advance_to(self, time: float) -> bool:
        """Advance to the first communication point at or after `time` (at most the stop time);
        returns and raises as ``step``."""
        sc = self.scenario
        n = round((time - sc.start) / sc.step)
        if sc.start + n * sc.step < time - 1e-9 * max(1.0, abs(time)):
            n += 1
        return self.step(max(0, n - self.tick))

    def run(self, progress: Progress | None = None, stop: StopFlag | None = None) -> bool:
        """Advance to the stop time; returns and raises as ``step``.

        Parameters
        ----------
        progress : callable, optional
            Called with 1000 every 1000 steps and with None at the end (a progress bar).
        stop : cosim.signals.StopFlag, optional
            A flag that, once set (by a signal), ends the run at the next step as an interrupt.
        """
        self._check_open("run")
        self._progress, self._stop = progress, stop
        if not self._started:
            self.initialize()
        else:
            self._master._progress = progress
            if stop is not None:
                self._master._stop = stop
        m = self._master
        if m.advance(self.scenario.n_steps):
            return True
        return self._ended()

    def _ended(self) -> bool:
        outcome = self._master.outcome
        if self._master._progress is not None:
            self._master.finish()
        if outcome.error is not None:
            err = outcome.error
            err.__traceback__ = None      # its traceback would keep the run's frames alive
            raise err
        if outcome.interrupted:
            raise KeyboardInterrupt(f"the run was interrupted at t = {outcome.time_reached:.6g} s")
        return False

    # -- probing and changing --------------------------------------------------------
    def get(self, name: str) -> Value:
        """The value of ``"Comp.variable"`` visible at the current time: for an output, what
        the other components see (a component stepping over several base steps shows its
        value from its last communication point); for an input or a parameter, its value
        in the FMU."""
        probe = self._probes.get(name)
        if probe is None:
            self._require_started("get")
            probe = self._probes[name] = self._probe(name)
        return probe()

    def _probe(self, name: str) -> Callable[[], Value]:
        comp, var = self._port(name, "Simulation.get")
        c = self._master.components[comp]
        v = c.variables[var]
        if v.causality == "output":
            block = c.outputs.get(exchange_type(v.type))
            if block is not None and var in block.index and block.published is not None:
                published, i = block.published, block.index[var]
                kind = {"Real": float, "Integer": int, "Enumeration": int, "Boolean": bool, "String": str}[v.type]
                return lambda: kind(published[i])
            k = self._master.multiples[comp]

            def at_communication_point() -> Value:     # an output neither connected nor recorded
                if self._master.tick % k:
                    raise ScenarioError("Simulation.get", name, f"{comp} steps every {k} base steps and is "
                                                                "between two communication points; record the "
                                                                "output to read it at every step")
                return c.get_value(var)
            return at_communication_point
        return lambda: c.get_value(var)

    def set(self, name: str, value: Value) -> None:
        """Set the input or tunable parameter ``"Comp.variable"`` to `value` now: its
        component's next step takes it (for a connected input or a fixed parameter, a
        ScenarioError naming the port)."""
        target = self._targets.get(name)
        if target is None:
            self._require_started("set")
            target = self._targets[name] = self._target(name, value)
        c, var, vtype = target
        if not value_fits(vtype, value):
            check_settable(c.variables[var], (c.name, var), value, {}, ("Simulation.set", name), SET)
        c.set_value(var, value, time=self.time)

    def _target(self, name: str, value: Value) -> tuple[Component, str, str]:
        comp, var = self._port(name, "Simulation.set")
        c = self._master.components[comp]
        self._check_settable(comp, var, value, ("Simulation.set", name), SET, "Simulation.set")
        return c, var, c.variables[var].type

    def _check_settable(self, comp: str, var: str, value: Value, source: tuple[str, str],
                        by: tuple[str, str] = ("an event", "events"), apart: str = "an event") -> None:
        """ScenarioError(source) unless `by` may set comp.var to `value` now (connections.check_settable;
        a shared member set apart by `apart`: shared.refuse_apart)."""
        connected = {con.dst: con for con in self.scenario.connections}
        check_settable(self._master.components[comp].variables[var], (comp, var), value, connected, source, by)
        if (comp, var) in self.scenario.shared:
            refuse_apart((comp, var), self.scenario.shared[(comp, var)], self._master.components, source, apart)

    def schedule(self, time: float, values: Mapping[str, Value]) -> None:
        """Set these inputs or tunable parameters at the first communication point at or after
        `time` (a scenario event, checked as one; applied before anything steps from there)."""
        self._require_started("schedule")
        if not self.time <= time < self.scenario.stop:
            raise ScenarioError("Simulation.schedule", "time", f"expected a time in [now, stop) = [{self.time}, "
                                                               f"{self.scenario.stop}) s, got {time}")
        events = []
        for name, value in values.items():
            comp, var = self._port(name, "Simulation.schedule")
            source = ("Simulation.schedule", name)
            self._check_settable(comp, var, value, source)
            events.append(Event(time, (comp, var), value, source))
        for ev in events:
            self._master.events.add(ev)

    def _port(self, name: str, what: str) -> tuple[str, str]:
        comp, dot, var = name.partition(".")
        comps = self._master.components
        if not dot or comp not in comps:
            raise ScenarioError(what, name, f"expected 'Component.variable' with a component of {', '.join(comps)}")
        if var not in comps[comp].variables:
            raise ScenarioError(what, name, f"{comp} ({comps[comp].path.name}) has no variable {var!r}")
        return comp, var

    def _require_started(self, what: str) -> None:
        self._check_open(what)
        if not self._started:
            raise RuntimeError(f"Simulation.{what}: call initialize() first")

    # -- results ---------------------------------------------------------------------
    def results(self) -> np.ndarray:
        """The rows recorded so far: a structured array, field ``time`` then one field per
        recorded ``"Comp.variable"`` (float64; String outputs as Python str)."""
        self._require_run("results")
        result = self._master.recorder.result()
        return result.rows() if isinstance(result, SpooledResult) else result

    def dataframe(self) -> pandas.DataFrame:
        """``results()`` as a pandas DataFrame indexed by time (pandas must be installed; it is
        not a dependency of exocosim)."""
        try:
            import pandas
        except ImportError:
            raise ImportError("Simulation.dataframe needs pandas (pip install pandas); results() gives the same "
                              "table as a numpy structured array") from None
        return pandas.DataFrame(self.results()).set_index("time")

    def summary(self) -> dict:
        """What summary.json holds for the run so far (complete or not, metrics, FMU hashes)."""
        self._require_run("summary")
        return self._summary(self._master.recorder.result())

    def _summary(self, result: np.ndarray | SpooledResult | None) -> dict:
        from .runner import make_summary, spool_warnings
        stop = self._stop if self._stop is not None else self._master._stop    # names the signal
        summary = make_summary(self.scenario, self._master, self._master.outcome, result, stop)
        summary["warnings"] += spool_warnings(self._master.recorder)
        return summary

    def save(self, out: str | Path, force: bool = False, plots: bool = True) -> dict:
        """Write what `cosim run` writes into the results directory `out`: results.csv,
        summary.json, the plots, the marker. `force` replaces an earlier results directory
        (never anything else: cosim.results_dir). Returns the summary written.

        Raises
        ------
        cosim.config.ScenarioError
            `out` may not be written (cosim.results_dir.check).
        cosim.results_dir.FallbackWritten
            The results went to a fallback folder, which it names.
        """
        from .runner import lidar_parameters, write_results
        self._require_run("save")
        results_dir.check(Path(out), force)
        result = self._master.recorder.result()
        summary = self._summary(result)
        write_results(Path(out), summary, self._master.recorder, result, self.scenario.name if plots else None,
                      lidar_parameters(self.scenario))
        return summary

    def _require_run(self, what: str) -> None:
        if not self._started:
            raise RuntimeError(f"Simulation.{what}: call initialize() first")

