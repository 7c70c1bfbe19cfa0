"""Run a scenario and write its results directory.

DIR/results.csv   time + component.variable columns (fmpy.util.read_csv reads it)
DIR/summary.json  complete or not, time reached, real-time factor, metrics, FMU hashes
DIR/*.png         plots

Everything is written into a temporary sibling directory that replaces DIR
only at the end, so DIR is never left half-written; an existing DIR is
replaced only with force=True. A run stopped by an FMU error still writes
what it recorded, with "complete": false and the FMU's log.
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import tempfile
from pathlib import Path

from .components import FMUError, file_sha256
from .config import ScenarioError, load_scenario
from .execution import Master, RunOutcome
from .metrics import scenario_metrics
from .observers import write_csv
from .plots import plot_run


def check_output_dir(out: Path, force: bool) -> None:
    if out.exists() and not force and (not out.is_dir() or any(out.iterdir())):
        raise ScenarioError(out, "", "output directory exists and is not empty; pass --force to replace it")


def run_scenario(scenario_path, out: Path | None, force: bool = False, progress=None, plots: bool = True):
    """Load, check, run; returns (summary dict, result array). Raises ScenarioError on a bad scenario."""
    scenario = load_scenario(scenario_path)
    if out is not None:
        check_output_dir(Path(out), force)
    master = Master(scenario)          # loads and checks the FMUs: ScenarioError on misfit
    outcome, recorder = None, None
    try:
        try:
            master.initialize()
        except FMUError as e:          # failed before the first step: nothing recorded
            outcome = RunOutcome(False, scenario.start, 0.0, 0.0, error=e)
        else:
            outcome, recorder = master.run(progress=progress)
    finally:
        err = outcome.error if outcome else None
        master.close(fatal_component=err.component if err and err.status == "fatal" else None)
    result = recorder.result() if recorder is not None else None
    summary = make_summary(scenario, master, outcome, result)
    if out is not None:
        write_results(Path(out), summary, result, scenario.name if plots else None)
    return summary, result


def make_summary(scenario, master: Master, outcome: RunOutcome, result) -> dict:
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
        "machine": {"node": platform.node(), "processor": platform.processor() or platform.machine(),
                    "cpus": os.cpu_count(), "python": platform.python_version()},
        "components": {name: {"fmu": str(spec.fmu), "sha256": file_sha256(spec.fmu),
                              "step": scenario.step * scenario.step_multiple(name)}
                       for name, spec in scenario.components.items()},
        "terminated": outcome.terminated,      # an FMU asked to end the run: {component, time, ...}
        "initial_value_sweeps": getattr(master, "init_sweeps", None),
        "warnings": outcome.warnings,
        "events_applied": getattr(getattr(master, "events", None), "applied", []),
        "error": None,
        "metrics_from": scenario.metrics_from,
        "metrics": (scenario_metrics(result[result["time"] >= scenario.metrics_from - 1e-12], scenario.metrics)
                    if result is not None else {}),
    }
    if outcome.error is not None:
        e = outcome.error
        s["error"] = {"component": e.component, "time": e.time, "call": e.call, "status": e.status,
                      "message": str(e), "fmu_log": e.log}
    if outcome.interrupted:
        s["error"] = {"message": "interrupted by the user"}
    return s


def write_results(out: Path, summary: dict, result, plot_title: str | None) -> None:
    out = out.resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        if result is not None:
            write_csv(tmp / "results.csv", result)
            if plot_title is not None and len(result) > 1:
                summary["plots"] = [p.name for p in plot_run(result, tmp, plot_title)]
        with open(tmp / "summary.json", "w") as f:
            json.dump(summary, f, indent=2, default=float)
            f.write("\n")
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.replace(out, old / out.name)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
