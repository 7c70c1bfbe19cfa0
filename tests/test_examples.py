"""The scripts of examples/ run to completion as a user runs them, and the figure each prints
is the one its results give (recomputed here from the files it wrote)."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from fmpy.util import read_csv

from cosim.metrics import whole_cycles

EXAMPLES = ROOT / "examples"


def run_example(name: str, out: Path, timeout: float = 600) -> str:
    p = subprocess.run([sys.executable, str(EXAMPLES / name), str(out)], capture_output=True, text=True,
                       cwd=ROOT, timeout=timeout)
    assert p.returncode == 0, p.stderr[-3000:]
    return p.stdout


def printed(text: str, label: str) -> float:
    m = re.search(rf"{re.escape(label)} = ([-0-9.e]+)", text)
    assert m, f"{label!r} not printed in: {text}"
    return float(m.group(1))


def m1_std(results_dir: Path) -> float:
    """The summary's M1 std (Task.M1 over the whole task cycles from metrics_from), from results.csv."""
    summary = json.loads((results_dir / "summary.json").read_text())
    r = read_csv(str(results_dir / "results.csv"))
    r = r[r["time"] >= summary["metrics_from"] - 1e-12]
    return float(np.std(r["Task.M1"][whole_cycles(r, "Task.phase")]))


def test_default_scenario(project_fmus, tmp_path):
    out = tmp_path / "free"
    text = run_example("default_scenario.py", out)
    assert printed(text, "M1 std") == pytest.approx(m1_std(out), abs=1e-6)   # printed with 6 decimals
    assert (out / "example_M1.png").stat().st_size > 10_000
    assert json.loads((out / "summary.json").read_text())["complete"]


def test_software_in_the_loop(project_fmus, tmp_path):
    out = tmp_path / "sil"
    text = run_example("software_in_the_loop.py", out)
    assert printed(text, "M1 std") == pytest.approx(m1_std(out), abs=1e-6)
    r = read_csv(str(out / "results.csv"))
    # the script's command, set every 10 ms, reaches the cobot's demand at its next step (2 ms later) only
    changed = r["time"][np.flatnonzero(np.diff(r["Cobot.F_demand"]) != 0) + 1]
    assert len(changed) > 100 and set(np.round(changed * 1000).astype(int) % 10) == {2}
    assert 0.0 <= r["Cobot.F_sup"].min() and r["Cobot.F_sup"].max() <= 150.0


@pytest.mark.slow
def test_identify_surrogate(project_fmus, tmp_path):
    """~1 min: two 60 s experiments, the fit, 30 s of the MPC on the new surrogate."""
    out = tmp_path / "sysid"
    text = run_example("identify_surrogate.py", out)
    assert printed(text, "M1 std") == pytest.approx(m1_std(out / "mpc"), abs=1e-6)
    summary = json.loads((out / "mpc" / "summary.json").read_text())
    assert summary["complete"] and (out / "surrogate.npz").is_file()
    from models.sysid import load_model
    assert load_model(out / "surrogate.npz").dt == 0.01


def test_parameter_study(project_fmus, tmp_path):
    """Three 12 s variants on a local Dask cluster (127.0.0.1, stopped by the sweep)."""
    import pyarrow.parquet as pq
    out = tmp_path / "study"
    text = run_example("parameter_study.py", out)
    rows = sorted(pq.read_table(out / "sweep.parquet").to_pylist(), key=lambda r: r["Arm.m_payload"])
    assert [r["Arm.m_payload"] for r in rows] == [0.0, 0.5, 1.0] and all(r["status"] == "done" for r in rows)
    stds = [m1_std(out / "runs" / r["id"]) for r in rows]
    assert printed(text, "M1 std growth") == pytest.approx(stds[-1] - stds[0], abs=2e-6)   # 6 decimals, twice
    # the gravity moment of the payload swings with the upper arm: more payload, more M1 variation
    assert stds[0] < stds[1] < stds[2]
    assert (out / "plots" / "M1_std_Nm_vs_Arm.m_payload.png").is_file()
