"""Run a scenario and write its results directory.

DIR/results.csv   time + component.variable columns (fmpy.util.read_csv reads it)
DIR/summary.json  complete or not, time reached, real-time factor, metrics, FMU hashes
DIR/*.png         plots
DIR/.cosim-results  the marker that lets a later run replace DIR with --force

Where the results may go, and how they are written so that none are lost, is
cosim.results_dir's contract. A run stopped by an FMU error or a signal still
writes what it recorded, with "complete": false. An FMU that refuses its
parameters at initialisation is bad input: ScenarioError naming the scenario
key. summary.json is strict JSON (non-finite numbers are null).
"""
from __future__ import annotations

import json
import math
import os
import platform
import re
from pathlib import Path

import numpy as np

from . import results_dir
from .components import FMUError, file_sha256
from .config import Scenario, ScenarioError, load_scenario
from .execution import Master, RunOutcome
from .metrics import scenario_metrics
from .observers import write_csv
from .plots import plot_run
from .signals import StopFlag, deferred


def run_scenario(scenario_path, out: Path | None, force: bool = False, progress=None, plots: bool = True,
                 stop: StopFlag | None = None):
    """Load (unless given a loaded Scenario), check, run; returns (summary dict, result). Raises
    ScenarioError on bad input (scenario, FMUs, output location, parameters an FMU refuses),
    results_dir.FallbackWritten if the results had to be written elsewhere.

    A cosim.simulation.Simulation run to its end in one call: the same code path as a
    scenario stepped from Python. The result is a structured array (time, then Comp.var
    fields) when `out` is None; with `out` the recorder streams the table to disk next to it
    (cosim.spool) and the result is a cosim.observers.SpooledResult read from there, valid as
    long as it is referenced."""
    from .simulation import Simulation
    scenario = scenario_path if isinstance(scenario_path, Scenario) else load_scenario(scenario_path)
    spool = None
    if out is not None:
        results_dir.check(Path(out), force)
        spool = results_dir.existing_parent(Path(out))   # the table streams there while the run goes on
    sim = Simulation(scenario, spool=spool)   # loads and checks the FMUs: ScenarioError on misfit
    try:
        if not stop:                   # else a signal during set-up: nothing to run
            sim.run(progress=progress, stop=stop)
    except (FMUError, KeyboardInterrupt):
        pass                           # the outcome says so; what was computed is kept
    finally:
        sim.close()
    if not sim.started:
        outcome = RunOutcome(False, scenario.start, 0.0, 0.0, interrupted=True)
        return make_summary(scenario, sim.master, outcome, None, stop), None
    recorder = sim.master.recorder
    result = recorder.result()
    summary = make_summary(scenario, sim.master, sim.outcome, result, stop)
    summary["warnings"] += spool_warnings(recorder)
    if out is not None:
        write_results(Path(out), summary, recorder, result, scenario.name if plots else None,
                      lidar_parameters(scenario))
    return summary, result


def spool_warnings(recorder) -> list[str]:
    return [f"results table could not be spooled to {r}; kept elsewhere" for r in recorder.relocations]


def lidar_parameters(scenario: Scenario) -> dict | None:
    """The Lidar component's scenario parameters (its frame plot redraws the rig with them);
    None without a Lidar."""
    if "Lidar" not in scenario.components:
        return None
    return {var: value for (comp, var), (value, _) in scenario.parameters.items() if comp == "Lidar"}


def write_results(out: Path, summary: dict, recorder, result, plot_title: str | None,
                  lidar: dict | None = None) -> None:
    """The results directory (cosim.results_dir.write): results.csv, summary.json, the plots
    (titled `plot_title`; None: none; `lidar`: the Lidar's parameters, for its frame plot)."""
    with deferred():
        try:
            results_dir.write(out, lambda folder: _fill(folder, summary, result, plot_title, lidar),
                              summary["scenario"])
        except results_dir.FallbackWritten as e:
            if e.kept is None and recorder.spool_folders:
                e.raw = recorder.keep_spool()     # nowhere to write results: the raw table stays
            raise


def initialisation_error(scenario: Scenario, e: FMUError) -> ScenarioError:
    """An FMU that fails while it is set up and initialised refused what the scenario gave it:
    name the scenario key of the parameter its log names, else the key of its FMU."""
    said = [line for line in e.log if line.startswith("[error]") or line.startswith("[fatal]")]
    reason = _first_reason(said[0].split("] ", 1)[-1]) if said else f"{e.call} returned {e.status}"
    reason = reason.split(" failed at t=", 1)[-1].split(": ", 1)[-1] if " failed at t=" in reason else reason
    mine = [(var, value, source) for (comp, var), (value, source) in scenario.parameters.items()
            if comp == e.component]
    for var, value, (file, key) in sorted(mine, key=lambda m: -len(m[0])):
        if var in reason or (isinstance(value, str) and value and value in reason):
            return ScenarioError(file, key, f"{e.component} refused it at initialisation: {reason}")
    file, key = scenario.components[e.component].source
    return ScenarioError(file, key, f"{e.component} failed to initialise ({e.call}): {reason}")


def _first_reason(message: str) -> str:
    """The line of an FMU's log message that says why. pythonfmu wraps a Python exception raised
    while instantiating as 'Fatal py exception encountered: ...' with the exception's repr on the
    last line: take that, unwrapped."""
    lines = [line for line in message.splitlines() if line.strip()] or [message]
    if not lines[0].startswith("Fatal py exception encountered"):
        return lines[0]
    m = re.fullmatch(r"\w+\(([\'\"])(.*)\1\)", lines[-1].strip())
    return m.group(2).replace("\\'", "'") if m else lines[-1].strip()


def make_summary(scenario, master: Master, outcome: RunOutcome, result, stop: StopFlag | None = None) -> dict:
    s = {
        "scenario": scenario.name,
        "scenario_file": str(scenario.path),
        "description": scenario.description,
        "complete": outcome.complete,
        "start_time": scenario.start,
        "stop_time": scenario.stop,
        "time_reached": outcome.time_reached,
        "base_step": scenario.step,
        "coupling": scenario.coupling,
        "order": list(scenario.components),
        "seed": scenario.seed,
        "wall_time_s": outcome.wall_time,
        "setup_time_s": outcome.setup_time,
        "real_time_factor": outcome.real_time_factor if outcome.wall_time > 0 else None,
        "realtime": pacer.stats() if (pacer := getattr(master, "pacer", None)) is not None else None,
        "machine": {"node": platform.node(), "processor": platform.processor() or platform.machine(),
                    "cpus": os.cpu_count(), "python": platform.python_version()},
        "components": {name: {"fmu": str(spec.fmu), "sha256": file_sha256(spec.fmu),
                              "step": scenario.step * scenario.step_multiple(name)}
                       for name, spec in scenario.components.items()},
        "rows": len(result) if result is not None else 0,
        "terminated": outcome.terminated,      # an FMU asked to end the run: {component, time, ...}
        "initial_value_sweeps": getattr(master, "init_sweeps", None),
        "warnings": outcome.warnings + fmu_warnings(master),
        "events_applied": getattr(getattr(master, "events", None), "applied", []),
        "error": None,
        "metrics_from": scenario.metrics_from,
        "metrics": (scenario_metrics(result[_first_row_at(result, scenario.metrics_from):], scenario.metrics)
                    if result is not None else {}),
    }
    if outcome.error is not None:
        e = outcome.error
        s["error"] = {"component": e.component, "time": e.time, "call": e.call, "status": e.status,
                      "message": str(e), "fmu_log": e.log}
    if outcome.interrupted:
        how = stop.name if stop else "KeyboardInterrupt"
        s["error"] = {"message": f"interrupted ({how})", "signal": how}
        s["interrupted"] = True
    return s


def fmu_warnings(master: Master) -> list[str]:
    """The warnings the FMUs logged (among each one's last LOG_KEEP messages), as "component: message"
    (a message that already starts with the component's name is not prefixed again): what an
    FMU that goes on after a fault says about it, e.g. PlcBridge's lost and recovered link."""
    out = []
    for name, c in getattr(master, "components", {}).items():
        for line in c.log:
            if line.startswith("[warning] "):
                text = line[len("[warning] "):].splitlines()[0]
                out.append(text if text.startswith(f"{name}: ") else f"{name}: {text}")
    return out


def _first_row_at(result, t: float) -> int:
    """The first row at or after t (rows are in time order)."""
    return int(np.searchsorted(result["time"], t - 1e-12, side="left"))


def _fill(folder: Path, summary: dict, result, plot_title: str | None, lidar: dict | None = None) -> None:
    if result is not None:
        write_csv(folder / "results.csv", result)
        if plot_title is not None and len(result) > 1:
            summary["plots"] = [p.name for p in plot_run(result, folder, plot_title, lidar)]
    with open(folder / "summary.json", "w") as f:
        json.dump(strict_json(summary), f, indent=2, allow_nan=False)
        f.write("\n")


def strict_json(x):
    """`x` with numpy scalars as Python numbers and every non-finite number as None."""
    if isinstance(x, dict):
        return {str(k): strict_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [strict_json(v) for v in x]
    if isinstance(x, np.ndarray):
        return strict_json(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
