"""Real-time pacing of the master (cosim/pacing.py, scenario keys realtime / rtf, cosim run --realtime)."""
from __future__ import annotations

import pytest
from conftest import ROOT, write_toml

from cosim.config import ScenarioError, load_scenario
from cosim.pacing import Pacer


class FakeClock:
    """A wall clock that advances only when slept on or worked on."""

    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        self.t += 1e-6            # each reading costs a microsecond (the spin terminates)
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s + 5e-5        # the OS wakes the sleeper 50 us late


def test_steps_start_when_due_and_late_ones_are_counted_without_drift():
    clock = FakeClock()
    pacer = Pacer(h=1e-3, n_steps=100, rtf=2.0, clock=clock, sleep=clock.sleep)
    pacer.start()
    w0 = pacer.w0
    for n in range(100):
        pacer.wait(n)
        assert clock.t >= w0 + n * 5e-4                    # never early: rtf 2 -> 0.5 ms per step
        clock.t += 1e-4 if n != 40 else 3e-3                # work; step 40 takes 6 steps' time
    s = pacer.stats()
    assert s["steps"] == 100 and s["rtf"] == 2.0
    late = pacer.lateness
    assert max(late[:41]) < 1e-5                            # on schedule up to the long step
    assert s["overruns"] == 6        # steps 41..46 start > 0.25 ms late: 2.5 ms, then 0.4 ms less per step
    assert late[41] == pytest.approx(3e-3 - 5e-4, abs=1e-5)
    assert max(late[50:]) < 1e-5                            # back on schedule: anchored at w0, no drift
    assert s["worst_lateness_s"] == pytest.approx(late[41], rel=1e-6)
    pacer.release()


def test_a_paced_run_freezes_the_collector_and_shortens_the_switch_interval_until_released():
    """While paced (start() to release()) the objects of before are out of the collector and the
    GIL's switch interval is at most SWITCH_S; release() (twice: harmless) restores both."""
    import gc
    import sys

    from cosim.pacing import SWITCH_S
    before = sys.getswitchinterval()
    assert gc.get_freeze_count() == 0 and before > SWITCH_S
    pacer = Pacer(1e-3, 10)
    pacer.start()
    try:
        assert gc.get_freeze_count() > 0 and sys.getswitchinterval() == pytest.approx(SWITCH_S)
    finally:
        pacer.release()
        pacer.release()
    assert gc.get_freeze_count() == 0 and sys.getswitchinterval() == before


def test_rtf_must_be_positive():
    with pytest.raises(ValueError, match="rtf"):
        Pacer(1e-3, 10, rtf=0.0)


@pytest.mark.parametrize("body, key", [("realtime = 1", "realtime"), ('rtf = "fast"', "rtf"),
                                       ("realtime = true\nrtf = 0.0", "rtf"), ("realtime = true\nrtf = -2", "rtf")])
def test_bad_pacing_keys_are_refused_naming_file_and_key(tmp_path, body, key):
    f = write_toml(tmp_path / "paced.toml", f'[scenario]\nbase = "{ROOT}/cosim/scenarios/free.toml"\n{body}\n')
    with pytest.raises(ScenarioError) as e:
        load_scenario(f)
    assert e.value.file == str(f) and e.value.key == f"scenario.{key}"


def test_pacing_is_off_unless_asked_and_the_override_sets_it():
    assert not load_scenario("free").realtime
    sc = load_scenario("free", realtime=0.5)
    assert sc.realtime and sc.rtf == 0.5


@pytest.mark.slow     # 10 s of wall time by design
def test_a_paced_run_keeps_wall_time_with_simulated_time(project_fmus, tmp_path):
    """`free` for 10 s at RTF 1 (it computes several times faster than real time on this
    machine): the stepping loop takes 10 s of wall time within 2 %, and the summary reports
    the pacing."""
    from cosim.runner import run_scenario
    f = write_toml(tmp_path / "rt.toml", f'[scenario]\nbase = "{ROOT}/cosim/scenarios/free.toml"\nname = "rt"\n'
                                          'stop = 10.0\nrealtime = true\n')
    import gc
    import sys
    before = sys.getswitchinterval()
    summary, _ = run_scenario(f, None)
    assert summary["complete"]
    assert sys.getswitchinterval() == before and gc.get_freeze_count() == 0   # the process as it was
    assert summary["wall_time_s"] == pytest.approx(10.0, rel=0.02)
    rt = summary["realtime"]
    assert rt["rtf"] == 1.0 and rt["steps"] == 10000 and rt["wall_behind_at_end_s"] < 0.2
