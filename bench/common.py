"""What the benchmarks share: the repository's paths, the test-stand scenarios they write
(overrides of the shipped scenarios, and the `sysid` experiment with overrides), and
running one in-process.

The benchmarks are the modules of this package, run from the repository root:

    python -m bench.bench_mpc

Importing this module loads no numerical library: a benchmark that fixes the BLAS thread
count may set it before or after importing this, as long as it is before numpy.
"""
from __future__ import annotations

import json
import os
import platform
from pathlib import Path

from cosim.config import load_scenario
from fmus.build_config import FMU_DIR as FMUS
from fmus.build_config import ROOT

__all__ = ["F_CAP", "FMUS", "NOMINAL", "RECORD", "REF", "ROOT", "SAMPLE", "SYSTEM", "T_FROM", "T_STOP",
           "TASK_PERIOD", "TUNING", "override", "run", "scenario", "shipped_parameters", "sysid_data", "sysid_run"]

SYSTEM = ROOT / "cosim" / "systems" / "teststand.toml"
T_FROM, T_STOP = 12.0, 60.0   # s: the metrics window of the closed-loop runs
SAMPLE = 0.01           # s, the controller's sample period: F_cmd changes at most once per sample
_STAND = load_scenario("mpc").parameters      # the stand's shared values (teststand.toml [shared])
TASK_PERIOD = _STAND[("Task", "period")][0]   # s, one task cycle
F_CAP = _STAND[("Cobot", "F_cap")][0]         # N, the force cap of the cobot and the MPC


def machine() -> str:
    """The machine line the benches print: host, processor, cores, Python."""
    return (f"{platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
            f"Python {platform.python_version()}")


def shipped_parameters(name: str) -> dict:
    """The [parameters] of the shipped scenario cosim/scenarios/<name>.toml, a file of its own
    (no base: what it inherits would be missing)."""
    import tomllib
    doc = tomllib.loads((ROOT / "cosim" / "scenarios" / f"{name}.toml").read_text())
    if "base" in doc["scenario"]:
        raise ValueError(f"{name}.toml has a base; read its parameters with cosim.config.load_scenario")
    return doc["parameters"]


NOMINAL = shipped_parameters("mpc")        # the stand's sensor, the Controller's default tuning
REF = NOMINAL["Controller.M1_ref"]         # N*m
# the Controller's parameters of `mpc` other than M1_ref: its tuning, as MpcSettings fields (none today:
# `mpc` runs the defaults)
TUNING = {k.split(".", 1)[1]: v for k, v in NOMINAL.items() if k.startswith("Controller.") and k != "Controller.M1_ref"}

RECORD = ["Task.M1", "Task.M1_meas", "Task.phase", "Cobot.F_sup", "Cobot.F_demand", "Arm.x_hand", "Arm.z_hand",
          "Task.x_hand_ref", "Task.z_hand_ref", "Arm.phi1", "Task.phi1_ref"]
CONTROLLER_RECORD = ["Controller.F_cmd", "Controller.status", "Controller.settled"]


def _toml_value(v) -> str:
    return json.dumps(str(v) if isinstance(v, Path) else v)


def override(out: Path, name: str, base: str, stop: float = T_STOP, parameters: dict | None = None,
             components: dict | None = None, shared: dict | None = None, record: list[str] | None = None) -> Path:
    """A scenario file that is the shipped scenario `base` (cosim/scenarios/<base>.toml, by
    inheritance: everything it sets holds) run to `stop` with metrics from T_FROM, these
    [parameters], [shared] values, component slots {slot: FMU path} and recorded columns
    (default RECORD, and CONTROLLER_RECORD when the run has the Controller slot); written
    next to the report (kept for reproduction)."""
    from cosim.config import resolve_scenario_path
    if record is None:
        has_controller = "Controller" in (components or {}) or "Controller" in load_scenario(base).components
        record = RECORD + (CONTROLLER_RECORD if has_controller else [])
    lines = ["[scenario]", f"base = {_toml_value(resolve_scenario_path(base).resolve())}", f"name = {json.dumps(name)}",
             f"stop = {stop!r}", f"metrics_from = {T_FROM!r}", f"record = {json.dumps(record)}"]
    for table, entries in (("parameters", parameters), ("shared", shared)):
        if entries:
            lines += [f"[{table}]"] + [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in entries.items()]
    if components:
        lines += ["[components]"] + [f"{slot} = {{ fmu = {_toml_value(fmu)} }}" for slot, fmu in components.items()]
    path = out / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def scenario(out: Path, name: str, extra_components: str = "", connections: str = "",
             parameters: dict | None = None, stop: float = T_STOP) -> Path:
    """A scenario file on the test-stand system, written next to the report (kept for reproduction)."""
    parameters = "\n".join(f'"{k}" = {json.dumps(v)}' for k, v in (parameters or {}).items())
    record = RECORD + (["Controller.F_cmd", "Controller.status"] if "Controller" in extra_components else [])
    text = (f'[scenario]\nname = "{name}"\nsystem = "{SYSTEM}"\nstop = {stop}\nstep = 0.001\n'
            f"metrics_from = {T_FROM}\nrecord = {json.dumps(record)}\n"
            f"[components]\n{extra_components}\n[connections]\n{connections}\n[parameters]\n{parameters}\n")
    path = out / f"{name}.toml"
    path.write_text(text)
    return path


def run(path: Path):
    """Run a scenario file in this process (no results directory); stop if it is incomplete."""
    from cosim.runner import run_scenario
    summary, result = run_scenario(path, None, plots=False)
    if not summary["complete"]:
        raise SystemExit(f"{path}: run incomplete: {summary['error']}")
    return summary, result


def sysid_run(out: Path, name: str, stop: float, noise: float, excitation_seed: int = 1, task_seed: int = 11):
    """The `sysid` experiment (components, connections, parameters) with these overrides."""
    import tomllib
    sysid = tomllib.loads((ROOT / "cosim" / "scenarios" / "sysid.toml").read_text())
    assert "base" not in sysid["scenario"], "sysid.toml is the base of the identification scenarios"
    par = {**sysid["parameters"], "Task.M1_noise_std": noise, "Excitation.seed": excitation_seed,
           "Task.seed": task_seed}
    path = scenario(out, name, f'Excitation = {{ fmu = "{FMUS / "Excitation.fmu"}", step = 0.002 }}',
                    "\n".join(f'"{k}" = "{v}"' for k, v in sysid["connections"].items()), par, stop)
    return run(path)[1]


def sysid_data(result, output: str = "Task.M1_meas"):
    """Support force demand -> `output` of a `sysid` run, as block means at the controller's sample."""
    from models.sysid import IOData
    return IOData(result["Cobot.F_demand"], result[output], float(result["time"][1] - result["time"][0]),
                  ["Cobot.F_demand"], [output], "sysid run", float(result["time"][0])).resampled(SAMPLE)


