"""The Python API (cosim.Simulation, cosim.ScenarioBuilder) on the project's FMUs.

What must hold: a scenario stepped through the API gives results bit-identical to
`cosim run` (whatever the step chunks), and `save` writes what `cosim run` writes;
get/set between steps act at the next step, exactly as a scenario event at that time;
set is refused on a connected input, a fixed parameter or a value of the wrong type,
naming the port; a scenario built in code gets the files' checks and messages.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from fmpy.util import read_csv

import cosim
from cosim import ScenarioBuilder, ScenarioError, Simulation
from cosim.config import SCENARIO_DIR

# summary.json keys that measure the machine, not the run
TIMING = {"wall_time_s", "setup_time_s", "real_time_factor"}


def short_free(tmp_path: Path, stop: float = 3.0, extra: str = "") -> Path:
    f = tmp_path / "short_free.toml"
    f.write_text(f'[scenario]\nbase = "{SCENARIO_DIR / "free.toml"}"\nname = "short_free"\nstop = {stop}\n{extra}')
    return f


def same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.tobytes() == b.tobytes()


def test_public_names():
    for name in cosim.__all__:
        assert getattr(cosim, name).__doc__, name
    with pytest.raises(AttributeError):
        cosim.nothing_of_that_name  # noqa: B018


def test_stepwise_equals_cosim_run(project_fmus, tmp_path):
    """One base step per call, then save(): results.csv byte-identical to `cosim run`'s, the
    summary equal but for the timings."""
    scenario = short_free(tmp_path)
    out_cli = tmp_path / "cli"
    p = subprocess.run([sys.executable, "-m", "cosim", "run", str(scenario), "--out", str(out_cli), "--quiet"],
                       capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    with Simulation(scenario) as sim:
        sim.initialize()
        steps = 0
        while sim.step():
            steps += 1
        assert steps + 1 == sim.scenario.n_steps and sim.done and sim.outcome.complete
        result = sim.results()
        sim.save(tmp_path / "api")
    assert (tmp_path / "api" / "results.csv").read_bytes() == (out_cli / "results.csv").read_bytes()
    assert same(result, read_csv(str(out_cli / "results.csv")))
    s_cli = json.loads((out_cli / "summary.json").read_text())
    s_api = json.loads((tmp_path / "api" / "summary.json").read_text())
    assert s_api.keys() == s_cli.keys()
    assert {k: v for k, v in s_api.items() if k not in TIMING} == {k: v for k, v in s_cli.items() if k not in TIMING}
    assert sorted(p.name for p in (tmp_path / "api").iterdir()) == sorted(p.name for p in out_cli.iterdir())


def test_chunks_do_not_change_the_numbers(project_fmus, tmp_path):
    """Steps of 1, 7, up to an off-grid time, then the rest: the batch run's numbers, in both
    couplings (Jacobi through a scenario built in code)."""
    for coupling in ("gauss-seidel", "jacobi"):
        b = ScenarioBuilder("chunks", base=short_free(tmp_path, 2.0), coupling=coupling)
        _, batch = cosim.run_scenario(b.build(), None)
        with Simulation(b) as sim:
            sim.step()
            sim.step(7)
            sim.advance_to(0.12345)
            assert sim.tick == 124 and sim.time == pytest.approx(0.124, abs=1e-12)
            assert len(sim.results()) == 125
            assert not sim.run()
            assert same(sim.results(), batch), coupling


def test_stepwise_multirate_fig7(project_fmus):
    """fig7_lqr: the LQR steps every 10 base steps; stepped one base step at a time, in odd
    chunks, the batch run's numbers."""
    b = ScenarioBuilder("fig7_short", base="fig7_lqr", stop=1.0)
    _, batch = cosim.run_scenario(b.build(), None)
    with Simulation(b) as sim:
        sim.initialize()
        while sim.time < 0.5:
            assert sim.step()
        while sim.step(3):
            pass
        assert same(sim.results(), batch)


def test_get_reads_the_row_set_acts_as_an_event(project_fmus, tmp_path):
    """get() between steps is the row at that time; set() at t_n gives the very numbers of a
    scenario event at t_n, and nothing before t_n changes."""
    base = short_free(tmp_path, 2.0)
    with_event = ScenarioBuilder("event", base=base).add_event(1.0, {"Cobot.profile_gain": 40.0})
    _, reference = cosim.run_scenario(with_event.build(), None)
    _, unchanged = cosim.run_scenario(ScenarioBuilder("plain", base=base).build(), None)
    with Simulation(base) as sim:
        sim.initialize()
        while sim.time < 1.0:
            sim.step()
            row = sim.results()[-1]
            assert row["time"] == sim.time
            assert sim.get("Arm.phi1") == row["Arm.phi1"] and sim.get("Cobot.F_sup") == row["Cobot.F_sup"]
        assert sim.get("Cobot.profile_gain") == 30.0
        sim.set("Cobot.profile_gain", 40.0)
        assert sim.get("Cobot.profile_gain") == 40.0
        sim.run()
        result = sim.results()
    assert same(result, reference)
    n = 1000                      # t = 1.0 s; the Cobot steps every 2 ms, from there next
    assert same(result[:n + 1], unchanged[:n + 1])
    assert result["Cobot.F_demand"][n + 2] != unchanged["Cobot.F_demand"][n + 2]
    assert not np.array_equal(result["Cobot.F_sup"][n + 2:], unchanged["Cobot.F_sup"][n + 2:])


def test_schedule_is_an_event(project_fmus, tmp_path):
    base = short_free(tmp_path, 1.0)
    _, reference = cosim.run_scenario(
        ScenarioBuilder("event", base=base).add_event(0.5, {"Cobot.profile_gain": 10.0}).build(), None)
    with Simulation(base) as sim:
        sim.initialize()
        sim.schedule(0.5, {"Cobot.profile_gain": 10.0})
        sim.run()
        assert same(sim.results(), reference)
        assert sim.summary()["events_applied"] == [{"time": 0.5, "target": "Cobot.profile_gain", "value": 10.0}]


@pytest.mark.parametrize("name, value, said", [
    ("Cobot.x_contact", 0.1, "Simulation.set: Cobot.x_contact: Cobot.x_contact is connected; a value from "
                             "Simulation.set would be overwritten"),
    ("Arm.phi1_0", 0.1, "Simulation.set: Arm.phi1_0: Arm.phi1_0 is a fixed parameter; Simulation.set can set "
                        "inputs and tunable parameters only"),
    ("Task.phi1", 0.1, "Simulation.set: Task.phi1: Task.phi1 is connected"),
    ("Arm.phi1", 0.1, "Arm.phi1 is a continuous output; Simulation.set can set inputs and tunable parameters only"),
    ("Cobot.profile_gain", "high", "Cobot.profile_gain is Real; expected a number, got 'high'"),
    ("Cobot.mode", 1.5, "Cobot.mode is Integer; expected an integer"),
    ("Cobot.nothing", 1.0, "Simulation.set: Cobot.nothing: Cobot (Cobot.fmu) has no variable 'nothing'"),
    ("Robot.F_cmd", 1.0, "Simulation.set: Robot.F_cmd: expected 'Component.variable' with a component of Task, "),
])
def test_set_refused_naming_the_port(project_fmus, tmp_path, name, value, said):
    with Simulation(short_free(tmp_path, 0.1)) as sim:
        sim.initialize()
        sim.step(3)
        with pytest.raises(ScenarioError) as e:
            sim.set(name, value)
        assert said in str(e.value)
        assert e.value.key == name
        sim.set("Cobot.profile_gain", 12.5)     # a refusal changes nothing else
        assert sim.step()


def test_set_refused_as_an_event_in_a_file_is(project_fmus, tmp_path):
    """The same check as a file's event on the same port (connections.check_settable)."""
    f = short_free(tmp_path, 0.1, '[[events]]\ntime = 0.05\nset = { "Cobot.x_contact" = 0.1 }\n')
    with pytest.raises(ScenarioError, match="Cobot.x_contact is connected; an event would be overwritten"):
        Simulation(f)


def test_builder_gets_the_files_checks(project_fmus, tmp_path):
    """The same key and message as a file with the same content; the file name is the builder's."""
    cases = [({"coupling": "jacobbi"}, 'coupling = "jacobbi"'), ({"stop": -1.0}, "stop = -1.0"),
             ({"step": 0.0007}, "step = 0.0007"), ({"colour": 1}, "colour = 1")]
    for settings, line in cases:
        f = tmp_path / "case.toml"
        f.write_text(f'[scenario]\nbase = "{SCENARIO_DIR / "free.toml"}"\nname = "case"\n{line}\n')
        with pytest.raises(ScenarioError) as from_file:
            Simulation(f)
        with pytest.raises(ScenarioError) as from_code:
            Simulation(ScenarioBuilder("case", base="free", **settings))
        assert (from_code.value.key, from_code.value.message) == (from_file.value.key, from_file.value.message)
        # the file at fault: the builder where the file case names the file, else the same base
        named = from_file.value.file
        assert from_code.value.file == ("<scenario case>" if named == str(f) else named)
    with pytest.raises(ScenarioError, match=r"^<scenario c>: parameters.Cobot.mod: Cobot \(Cobot.fmu\): missing "):
        Simulation(ScenarioBuilder("c", base="free").set_parameter("Cobot.mod", 1))
    with pytest.raises(ScenarioError, match=r"^<scenario c>: components.Extra.fmu: FMU file not found: "):
        Simulation(ScenarioBuilder("c", base="free").add_component("Extra", tmp_path / "none.fmu"))
    with pytest.raises(ScenarioError, match="Cobot.F_cap = 100.0, but the system shares it"):
        ScenarioBuilder("c", base="free").set_parameter("Cobot.F_cap", 100.0).build()


def test_system_built_in_code_is_the_file(project_fmus, tmp_path):
    """The test stand's system file rebuilt by the builder's calls gives `free`'s numbers."""
    system_file = ROOT / "cosim" / "systems" / "teststand.toml"
    system = tomllib.loads(system_file.read_text())
    b = ScenarioBuilder("free_in_code", stop=1.0, step=0.001, coupling="gauss-seidel",
                        order=system["system"]["order"])
    for name, c in system["components"].items():
        b.add_component(name, (system_file.parent / c["fmu"]).resolve(), step=c["step"])
    for dst, src in system["connections"].items():
        b.connect(dst, src)
    b.set_parameters(system["parameters"])
    for s in system["shared"].values():       # a system in code has no [shared] table: its members
        for member in s["parameters"]:
            if member.split(".")[0] in system["components"]:
                b.set_parameter(member, s["value"])
    b.set_parameters({"Cobot.mode": 2, "Cobot.profile_gain": 30.0})
    _, reference = cosim.run_scenario(short_free(tmp_path, 1.0), None)
    with Simulation(b) as sim:
        sim.run()
        assert same(sim.results(), reference)


def test_context_manager_frees_the_fmus_on_error(project_fmus, tmp_path):
    with pytest.raises(ValueError, match="in the script"):
        with Simulation(short_free(tmp_path, 0.1)) as sim:
            sim.initialize()
            sim.step(5)
            raise ValueError("in the script")
    assert not any(c.instantiated for c in sim.master.components.values())
    assert len(sim.results()) == 6            # what was computed stays readable
    with pytest.raises(RuntimeError, match="closed"):
        sim.step()


def test_before_initialize(project_fmus, tmp_path):
    sim = Simulation(short_free(tmp_path, 0.1))
    try:
        with pytest.raises(RuntimeError, match="initialize"):
            sim.get("Arm.phi1")
        assert sim.time == 0.0 and not sim.started
        assert sim.step()                     # initialises on the first step
        assert sim.tick == 1
    finally:
        sim.close()


def test_dataframe(project_fmus, tmp_path):
    with Simulation(short_free(tmp_path, 0.05)) as sim:
        sim.run()
        try:
            import pandas  # noqa: F401
        except ImportError:
            with pytest.raises(ImportError, match="pandas"):
                sim.dataframe()
            return
        df = sim.dataframe()
        assert list(df.index) == list(sim.results()["time"]) and "Arm.phi1" in df.columns


def test_run_scenario_is_a_simulation(project_fmus, tmp_path, monkeypatch):
    """`cosim run` goes through Simulation.run: one implementation."""
    calls = []
    original = Simulation.run

    def spy(self, *args, **kwargs):
        calls.append(self.scenario.name)
        return original(self, *args, **kwargs)
    monkeypatch.setattr(Simulation, "run", spy)
    from cosim.cli import main
    assert main(["run", str(short_free(tmp_path, 0.05)), "--out", str(tmp_path / "o"), "--quiet",
                 "--no-plots"]) == 0
    assert calls == ["short_free"]


def test_test_fmus_in_code_set_at_the_next_step_and_an_fmu_error(test_fmus, tmp_path):
    """A system of the plain test FMUs built in code: a set input is what the next step sees;
    an FMU failing mid-run raises FMUError from step(), and what was computed is kept and saved
    as `cosim run` would (complete: false)."""
    b = (ScenarioBuilder("clock", stop=1.0, step=0.01)
         .add_component("Clock", test_fmus / "StepClock.fmu")
         .add_component("Fail", test_fmus / "Failing.fmu", step=0.02)
         .connect("Fail.u", "Clock.t_step"))
    with Simulation(b) as sim:
        sim.initialize()
        sim.step(3)
        sim.set("Clock.u", 3.0)
        assert sim.get("Clock.u_seen") == 0.0 and sim.get("Clock.u") == 3.0
        sim.step()
        assert sim.get("Clock.u_seen") == 3.0 and sim.get("Clock.t_step") == pytest.approx(0.03)
        with pytest.raises(cosim.FMUError, match="component Fail at t = 0.5 s: fmi2DoStep"):
            while sim.step():
                pass
        assert sim.done and not sim.outcome.complete and sim.time == pytest.approx(0.5)
        assert len(sim.results()) == 51
        summary = sim.save(tmp_path / "out")
    assert not summary["complete"] and summary["error"]["component"] == "Fail"
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["time_reached"] == pytest.approx(0.5)


def test_get_of_an_output_not_recorded(project_fmus, tmp_path):
    """Read from the FMU at its communication points; refused between them (its value there would
    be from its future)."""
    with Simulation(ScenarioBuilder("rec", base=short_free(tmp_path, 0.1), record=["Arm.phi1"])) as sim:
        sim.initialize()
        sim.step(2)                              # the Cobot (2 ms) is at a communication point
        assert isinstance(sim.get("Cobot.F_sup"), float)
        sim.step()
        with pytest.raises(ScenarioError, match="Cobot steps every 2 base steps"):
            sim.get("Cobot.F_sup")
        assert sim.results().dtype.names == ("time", "Arm.phi1")


def test_ctrl_c_ends_the_run_at_a_tick_boundary(project_fmus, tmp_path):
    """SIGINT while stepping never reaches an FMU (a pythonfmu FMU would turn the KeyboardInterrupt
    into fmi2Fatal): step() raises KeyboardInterrupt after the tick, and what was computed is kept."""
    import signal
    script = tmp_path / "interrupted.py"
    script.write_text(f'''import sys
import cosim
from cosim.cli import exit_process
with cosim.Simulation({str(short_free(tmp_path, 30.0))!r}) as sim:
    sim.step()
    try:
        print("stepping", flush=True)
        sim.run()                 # the signal comes while this runs
    except KeyboardInterrupt:
        summary = sim.save({str(tmp_path / "out")!r})
        print("interrupted", len(sim.results()), sim.tick, summary["error"]["signal"], flush=True)
exit_process(0)
''')
    p = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         cwd=ROOT)
    assert p.stdout is not None and p.stdout.readline().strip() == "stepping"
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    word, rows, tick, signame = out.split()
    assert word == "interrupted" and int(rows) == int(tick) + 1 and 1 < int(tick) < 30000 and signame == "SIGINT"
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert not summary["complete"] and summary["interrupted"] and summary["rows"] == int(rows)
