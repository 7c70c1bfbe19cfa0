"""cosim sweep: expansion, checks, and real sweeps on a Dask cluster started on 127.0.0.1.

The sweeps run the project's FMUs in short scenarios (a second or a few of simulated
time) with few variants; the shipped studies and bench/bench_sweep.py run long and are
not here.
"""
from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from cosim.config import ScenarioError
from cosim.sweep import load_sweep, run_sweep
from cosim.sweep.variants import resolve

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "cosim" / "scenarios"


def sweep_file(tmp_path: Path, body: str, scenario: str = "free", name: str = "s.toml", extra: str = "") -> Path:
    p = tmp_path / name
    p.write_text(f'[sweep]\nscenario = "{SCENARIOS / (scenario + ".toml")}"\n{extra}\n{body}')
    return p


# -- expansion (no FMUs) -------------------------------------------------------------------
def test_grid_expands_to_every_combination_last_name_fastest(tmp_path):
    s = load_sweep(sweep_file(tmp_path, '[grid]\n"Arm.m_payload" = { start = 0.0, stop = 1.0, num = 3 }\n'
                                        '"Muscles.force_scale" = [0.8, 0.9, 1.1, 1.2]\n'))
    assert len(s.variants) == 12
    assert s.names == ["Arm.m_payload", "Muscles.force_scale"]
    assert [v["Arm.m_payload"] for v in s.variants[:5]] == [0.0, 0.0, 0.0, 0.0, 0.5]
    assert [v["Muscles.force_scale"] for v in s.variants[:4]] == [0.8, 0.9, 1.1, 1.2]
    assert s.variants[-1] == {"Arm.m_payload": 1.0, "Muscles.force_scale": 1.2}   # linspace keeps both ends
    assert s.sources[0] == {"Arm.m_payload": "grid.Arm.m_payload", "Muscles.force_scale": "grid.Muscles.force_scale"}


def test_parts_combine_as_a_product(tmp_path):
    s = load_sweep(sweep_file(tmp_path, '[grid]\nstop = [1.0, 2.0]\n'
                                        '[[list]]\n"Task.t_start" = 0.0\n[[list]]\n"Task.t_start" = 1.5\n'
                                        '[[list]]\n"Task.t_start" = 3.0\n'
                                        '[random]\nn = 5\nseed = 3\n'
                                        '"Arm.m_payload" = { dist = "uniform", low = 0.0, high = 1.0 }\n'))
    assert len(s.variants) == 2 * 3 * 5
    assert len({json.dumps(v, sort_keys=True) for v in s.variants}) == 30
    assert s.sources[7]["Task.t_start"] == "list[1].Task.t_start"


def test_random_sample_is_reproducible_from_its_seed_and_within_its_distribution(tmp_path):
    def draws(seed: int, n: int = 2000):
        s = load_sweep(sweep_file(tmp_path, f'[random]\nn = {n}\nseed = {seed}\n'
                                            '"Arm.m_payload" = { dist = "uniform", low = 0.2, high = 0.7 }\n'
                                            '"Muscles.force_scale" = { dist = "normal", mean = 1.0, std = 0.1 }\n'))
        assert len(s.variants) == n
        return (np.array([v["Arm.m_payload"] for v in s.variants]),
                np.array([v["Muscles.force_scale"] for v in s.variants]))
    u, g = draws(7)
    u2, g2 = draws(7)
    u3, _ = draws(8)
    assert np.array_equal(u, u2) and np.array_equal(g, g2)
    assert not np.array_equal(u, u3)
    assert u.min() >= 0.2 and u.max() < 0.7
    n = len(g)
    # a sample mean is within 5 standard errors of the mean, the std within 5 of its own (~std/sqrt(2n))
    assert abs(g.mean() - 1.0) < 5 * 0.1 / np.sqrt(n)
    assert abs(g.std() - 0.1) < 5 * 0.1 / np.sqrt(2 * n)
    assert abs(u.mean() - 0.45) < 5 * (0.5 / np.sqrt(12)) / np.sqrt(n)


BAD_SPECS = [   # (body, extra [sweep] lines, the key the error must name)
    ('[grid]\n"Arm.m_payload" = [0.0]\n[grids]\nx = 1\n', "", "grids"),
    ('[grid]\n"Arm.m_payload" = [0.0]\n', "timeout = -1.0", "sweep.timeout"),
    ('[grid]\n"Arm.m_payload" = [0.0]\n', "timeouts = 1.0", "sweep.timeouts"),
    ('[grid]\n"Arm.m_payload" = []\n', "", "grid.Arm.m_payload"),
    ('[grid]\n"Arm.m_payload" = [0.0, "a"]\n', "", "grid.Arm.m_payload"),
    ('[grid]\n"Arm.m_payload" = [0.5, 0.5]\n', "", "grid.Arm.m_payload[1]"),
    ('[grid]\n"Arm.m_payload" = { start = 0.0, stop = 1.0, num = 0 }\n', "", "grid.Arm.m_payload.num"),
    ('[random]\nn = 3\n"Arm.m_payload" = { dist = "uniform", low = 0.0, high = 1.0 }\n', "", "random.seed"),
    ('[random]\nn = 3\nseed = 1\n"Arm.m_payload" = { dist = "gamma", low = 0.0, high = 1.0 }\n', "",
     "random.Arm.m_payload.dist"),
    ('[random]\nn = 3\nseed = 1\n"Arm.m_payload" = { dist = "uniform", low = 1.0, high = 1.0 }\n', "",
     "random.Arm.m_payload.high"),
    ('[grid]\n"Arm.m_payload" = [0.0]\n[random]\nn = 2\nseed = 1\n'
     '"Arm.m_payload" = { dist = "uniform", low = 0.0, high = 1.0 }\n', "", "random.Arm.m_payload"),
    ('[grid]\n"Arm.m_payload" = [0.0]\n[[plot]]\nmetric = "M1_std_Nm"\nx = "Arm.m_mass"\n', "", "plot[0].x"),
    ('[grid]\n"Arm.m_payload" = [0.0]\n[[plot]]\nmetric = "M1_sdt_Nm"\nx = "Arm.m_payload"\n', "",
     "plot[0].metric"),
    ('[[list]]\n"Arm.m_payload" = 0.1\n[[list]]\n"Arm.m_payload" = 0.1\n', "", "list[1]"),
    ("", "", ""),     # nothing varies: the file is named
]


@pytest.mark.parametrize("body,extra,key", BAD_SPECS)
def test_a_bad_sweep_file_is_refused_naming_file_and_key(tmp_path, body, extra, key):
    path = sweep_file(tmp_path, body, extra=extra)
    with pytest.raises(ScenarioError) as e:
        load_sweep(path)
    assert e.value.file == str(path) and e.value.key == key, str(e.value)


def test_cli_refuses_a_bad_sweep_file_with_one_line_and_exit_2(tmp_path, capsys):
    from cosim.cli import main
    path = sweep_file(tmp_path, '[grid]\n"Arm.m_payload" = { start = 0.0, stop = 1.0, num = -2 }\n')
    assert main(["sweep", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{path}: grid.Arm.m_payload.num:" in err[0], err
    assert not (tmp_path / "o").exists()          # nothing written for a refused sweep


# -- resolution against the scenario and its FMUs -----------------------------------------------
BAD_VARIANTS = [   # checked as cosim run checks a scenario, named by the sweep's key
    ('[grid]\n"Arm.m_paylod" = [0.0, 1.0]\n', "free", "grid.Arm.m_paylod"),
    ('[grid]\nstop = [1.0005]\n', "free", "grid.stop"),
    ('[[list]]\nController = "NoSuchController"\n', "mpc", "list[0].Controller"),
    ('[[list]]\nRobot = "Cobot"\n', "free", "list[0].Robot"),
    ('[grid]\n"shared.task_perod" = [5.0]\n', "free", "grid.shared.task_perod"),
    ('[grid]\n"Cobot.profile_period" = [5.0]\n', "free", "grid.Cobot.profile_period"),   # a shared member alone
]


@pytest.mark.parametrize("body,scenario,key", BAD_VARIANTS)
def test_a_variant_the_scenario_or_its_fmus_refuse_names_the_sweep_key(project_fmus, tmp_path, body, scenario, key):
    path = sweep_file(tmp_path, body, scenario)
    with pytest.raises(ScenarioError) as e:
        resolve(load_sweep(path))
    assert e.value.file == str(path) and e.value.key == key, str(e.value)


def test_variant_ids_follow_the_resolved_inputs(project_fmus, tmp_path):
    body = '[grid]\n"Arm.m_payload" = [0.0, 0.5]\n'
    a = resolve(load_sweep(sweep_file(tmp_path, body)))
    b = resolve(load_sweep(sweep_file(tmp_path, '# another file, same variants\n' + body, name="t.toml")))
    assert [v.id for v in a] == [v.id for v in b] and a[0].id != a[1].id
    c = resolve(load_sweep(sweep_file(tmp_path, body.replace("0.5", "0.25"))))
    assert c[0].id == a[0].id and c[1].id != a[1].id


# -- sweeps on Dask ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scheduler():
    """A Dask scheduler and two process workers on 127.0.0.1, closed after the module."""
    from distributed import LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        yield cluster.scheduler_address


def rows(out: Path) -> list[dict]:
    import pyarrow.parquet as pq
    return pq.read_table(out / "sweep.parquet").to_pylist()


def test_a_failing_and_a_timed_out_variant_are_rows_and_the_rest_go_on(project_fmus, tmp_path, scheduler):
    path = sweep_file(tmp_path, '[[list]]\n"Muscles.force_scale" = 1.0\nstop = 1.0\n'
                                '[[list]]\n"Muscles.force_scale" = -1.0\nstop = 1.0\n'   # the FMU refuses it at set-up
                                '[[list]]\n"Task.t_start" = 0.0\nstop = 120.0\n'        # runs into the timeout
                                '[[list]]\n"Arm.m_payload" = 0.5\nstop = 1.0\n'
                                '[[plot]]\nmetric = "M1_std_Nm"\nx = "Arm.m_payload"\n', extra="timeout = 10.0")
    out = tmp_path / "out"
    table = run_sweep(path, out, scheduler=scheduler, progress=False)
    r = table.to_pylist()
    assert [x["status"] for x in r] == ["done", "error", "timeout", "done"]
    assert r[1]["error"].startswith(f"{path}: list[1].Muscles.force_scale: Muscles refused it"), r[1]["error"]
    assert 0 < r[2]["time_reached_s"] < 120.0 and "timeout after 10 s" in r[2]["error"]
    kept = json.loads((out / "runs" / r[2]["id"] / "summary.json").read_text())
    assert kept["complete"] is False and kept["rows"] > 1        # what it computed is kept
    for x in (r[0], r[3]):
        s = json.loads((out / "runs" / x["id"] / "summary.json").read_text())
        assert s["complete"] and x["M1_std_Nm"] == s["metrics"]["M1_std_Nm"]
        assert x["sha256.Arm"] == s["components"]["Arm"]["sha256"] and len(x["sha256.Arm"]) == 64
    assert rows(out) == r                                            # parquet = the returned table
    import csv
    with open(out / "sweep.csv") as f:
        csv_rows = list(csv.DictReader(f))
    assert [x["status"] for x in csv_rows] == [x["status"] for x in r]
    assert float(csv_rows[3]["M1_std_Nm"]) == r[3]["M1_std_Nm"]   # full precision in the CSV
    assert (out / "plots" / "M1_std_Nm_vs_Arm.m_payload.png").is_file()


def _run_alone(tmp_path: Path, name: str, text: str) -> bytes:
    scenario = tmp_path / f"{name}.toml"
    scenario.write_text(text)
    out = tmp_path / f"alone-{name}"
    p = subprocess.run([sys.executable, "-m", "cosim", "run", str(scenario), "--out", str(out), "--quiet",
                        "--no-plots"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return (out / "results.csv").read_bytes()


def test_a_variants_results_are_bit_identical_to_the_scenario_run_alone(project_fmus, tmp_path):
    """A swap and a parameter, on the default local cluster (one worker: the second variant runs
    in a process that already ran the first), against `cosim run` of hand-written overrides."""
    path = sweep_file(tmp_path, '[grid]\nstop = [1.0]\nmetrics_from = [0.0]\n'
                                '[[list]]\nController = "ControllerC"\n[[list]]\n"Arm.m_payload" = 0.3\n', "mpc",
                      extra="run_plots = false")
    out = tmp_path / "out"
    r = run_sweep(path, out, workers=1, progress=False).to_pylist()
    assert [x["status"] for x in r] == ["done", "done"]
    base = f'[scenario]\nbase = "{SCENARIOS / "mpc.toml"}"\nname = "mpc"\nstop = 1.0\nmetrics_from = 0.0\n'
    swapped = _run_alone(tmp_path, "c", base + f'[components]\nController = {{ fmu = "{project_fmus / "ControllerC.fmu"}" }}\n')
    payload = _run_alone(tmp_path, "p", base + '[parameters]\n"Arm.m_payload" = 0.3\n')
    assert (out / "runs" / r[0]["id"] / "results.csv").read_bytes() == swapped
    assert (out / "runs" / r[1]["id"] / "results.csv").read_bytes() == payload
    assert swapped != payload
    s = json.loads((out / "runs" / r[0]["id"] / "summary.json").read_text())
    assert s["components"]["Controller"]["fmu"].endswith("ControllerC.fmu")
    assert r[0]["sha256.Controller"] != r[1]["sha256.Controller"]


def test_an_interrupted_sweep_keeps_what_finished_and_resumes(project_fmus, tmp_path, scheduler):
    """Stopped once the first variant is done (as Ctrl-C stops `cosim sweep`); the rerun skips the
    done variants (their results untouched) and runs the rest."""
    from cosim.signals import StopFlag
    path = sweep_file(tmp_path, '[grid]\nstop = [3.0]\n"Arm.m_payload" = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]\n'
                                '[[plot]]\nmetric = "M1_std_Nm"\nx = "Arm.m_payload"\ny = "stop"\n',
                      extra="run_plots = false")
    out = tmp_path / "out"
    stop = StopFlag()

    def stop_after_first():
        while not stop:
            for f in (out / "rows").glob("*.json") if (out / "rows").is_dir() else []:
                if json.loads(f.read_text())["status"] == "done":
                    stop.signum = 2
            time.sleep(0.05)
    watcher = threading.Thread(target=stop_after_first, daemon=True)
    watcher.start()
    first = run_sweep(path, out, scheduler=scheduler, progress=False, stop=stop).to_pylist()
    watcher.join(1)
    done = [x for x in first if x["status"] == "done"]
    assert done and len(done) < len(first), [x["status"] for x in first]
    assert {x["status"] for x in first} <= {"done", "interrupted", "not run"}
    stamps = {x["id"]: (out / "runs" / x["id"] / "summary.json").stat().st_mtime_ns for x in done}
    second = run_sweep(path, out, scheduler=scheduler, progress=False).to_pylist()
    assert [x["status"] for x in second] == ["done"] * 6
    assert [x["id"] for x in second] == [x["id"] for x in first]
    for x in second:
        if x["id"] in stamps:     # skipped: the same results and the same row
            assert (out / "runs" / x["id"] / "summary.json").stat().st_mtime_ns == stamps[x["id"]]
            assert x == next(d for d in done if d["id"] == x["id"])
    assert rows(out) == second
    other = sweep_file(tmp_path, '[grid]\nstop = [3.0]\n', name="other.toml")
    with pytest.raises(ScenarioError, match="holds the sweep 's', not 'other'"):
        run_sweep(other, out, scheduler=scheduler, progress=False)
    assert (out / "plots" / "M1_std_Nm_vs_Arm.m_payload_and_stop.png").is_file()


def test_cli_sweep_on_a_scheduler_by_address(project_fmus, tmp_path, scheduler, capsys):
    from cosim.cli import main
    path = sweep_file(tmp_path, '[grid]\nstop = [0.5]\n"Task.t_start" = [0.0, 0.25]\n', extra="run_plots = false")
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--scheduler", scheduler, "--quiet"]) == 0
    assert "2 variants: 2 done" in capsys.readouterr().out
    assert main(["sweep", str(path), "--out", str(out), "--scheduler", scheduler, "--workers", "2"]) == 2
    assert main(["sweep", str(path), "--out", str(tmp_path), "--scheduler", "tcp://127.0.0.1:1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"cosim: error: {tmp_path}: is a non-empty directory") or "--scheduler" in err[-1], err


# -- the [identify] step ------------------------------------------------------------------------
IDENTIFY = ('[grid]\nstop = [30.0, 36.0]\n[identify]\ninput = "Cobot.F_demand"\noutput = "Task.M1_meas"\n'
            'method = "delay-dmdc"\noptions = {{ {options} }}\nvalidation = "sysid_val"\n')


@pytest.mark.parametrize("options,key,says", [
    ('rank = 0', "identify.options", "--rank"),
    ('order = 4', "identify.options", "--order: only for --method"),
    ('dleays = 5', "identify.options", "unrecognized arguments"),
])
def test_identify_options_are_checked_as_the_command_line_checks_them(tmp_path, options, key, says):
    from cosim.sweep.identification import parse
    spec = load_sweep(sweep_file(tmp_path, IDENTIFY.format(options=options), "sysid"))
    with pytest.raises(ScenarioError) as e:
        parse(spec.identify, spec.path)
    assert e.value.file == str(spec.path) and e.value.key == key and says in e.value.message, str(e.value)


@pytest.mark.slow
def test_identify_step_fits_and_validates_each_variant_and_resumes(project_fmus, tmp_path, scheduler):
    path = sweep_file(tmp_path, IDENTIFY.format(options='dt = 0.01, delays = 10, period = "6", rank = 10'), "sysid",
                      extra="run_plots = false")
    out = tmp_path / "out"
    r = run_sweep(path, out, scheduler=scheduler, progress=False).to_pylist()
    assert [x["status"] for x in r] == ["done", "done"], [x["error"] for x in r]
    for x in r:
        report = json.loads((out / "models" / f"{x['id']}.json").read_text())
        assert x["fit_horizon"] == report["fit_horizon"] and 0 < x["fit_horizon"] <= 100
        assert x["whole_cycles"] == round(x["stop"] / 6.0)
    stamp = (out / "models" / f"{r[0]['id']}.json").stat().st_mtime_ns
    again = run_sweep(path, out, scheduler=scheduler, progress=False).to_pylist()
    assert again == r and (out / "models" / f"{r[0]['id']}.json").stat().st_mtime_ns == stamp
