"""HAVOK-MPC: limits under any input, tracking on the surrogate, Python vs C-source FMU."""
import math
import re
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, write_toml
from hypothesis import given, settings
from hypothesis import strategies as st

from fmus.build_config import MODEL_DATA  # the default surrogate (phase-segmented)
from fmus.build_config import MODEL_FILE as MODEL
from models.mpc import (
    LearningSchedule,
    MpcSettings,
    MpcStatus,
    SampleClock,
    SampledMPC,
    SmoothedHistory,
    SurrogateMPC,
    best_constant_reference,
    binomial_kernel,
)
from models.sysid import DelayDMDc, IOData, load_model


def default_time_invariant():
    """The default surrogate's time-invariant fit: the tests with plant = model step the
    window state with A, which has no phase."""
    return load_model(MODEL).time_invariant()



values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e3, 1e3))


@settings(max_examples=60, deadline=None)
@given(ys=st.lists(values, min_size=1, max_size=150), rs=st.lists(values, min_size=1, max_size=150),
       phases=st.lists(values, min_size=1, max_size=150), F_cap=st.floats(1.0, 150.0),
       rate=st.floats(10.0, 5000.0))
def test_never_outside_limits_or_faster_than_the_rate(small_model, ys, rs, phases, F_cap, rate):
    """Whatever the measurements, references and task phases (NaN, inf, huge, running
    backwards), after a realistic warm-up (the task's phase advancing, so that the MPC
    runs): every command lies in [0, F_cap] and changes by at most rate * dt."""
    ctrl = SampledMPC(small_model, MpcSettings(horizon=0.2, n_moves=5, F_cap=F_cap, rate_limit=rate))
    dt, P = small_model.dt, small_model.window.period
    rng = np.random.default_rng(0)
    u_prev, k = 0.0, 0
    for k in range(small_model.window.first + 5):          # fill the window with plausible data
        u = ctrl.step(k * dt, float(rng.normal()), -2.0, (k / P) % 1.0)
        assert 0.0 <= u <= F_cap and abs(u - u_prev) <= rate * dt * (1 + 1e-9)
        u_prev = u
    assert ctrl.status != MpcStatus.WARMING_UP              # the MPC, not the warm-up, takes the inputs below
    for j in range(max(len(ys), len(rs), len(phases))):
        t = (k + 1 + j) * dt
        u = ctrl.step(t, ys[j % len(ys)], rs[j % len(rs)], phases[j % len(phases)])
        assert math.isfinite(u) and 0.0 <= u <= F_cap, u
        assert abs(u - u_prev) <= rate * dt * (1 + 1e-9) + 1e-12
        if not (math.isfinite(ys[j % len(ys)]) and math.isfinite(rs[j % len(rs)])):
            assert ctrl.status == MpcStatus.INPUT_NOT_FINITE
        u_prev = u


def test_warm_up_feedback_holds_the_reference_on_a_static_plant(small_model):
    """Until the window is full the MPC has no state; the warm-up integral feedback
    commands. On a plant y = d - 0.2 u (the support lowers the torque, as the surrogate
    says: warmup_direction +1) with a step of d at 0.5 s, y settles at the reference
    (integral action: u_k+1 = 0.9 u_k + 0.5 (d - r) at gain 50, dt 10 ms; to 1e-9 N*m
    after 5 s), every command within [0, F_cap] and the rate limit. SampledMPC uses it
    for every sample before the window is full; with warmup_gain 0 the command stays 0."""
    settings = MpcSettings(horizon=0.2, n_moves=5, warmup_gain=50.0, rate_limit=2000.0)
    mpc = SurrogateMPC(small_model, settings)
    assert mpc.warmup_direction == 1.0
    dt, r, u, y = small_model.dt, -2.0, 0.0, 0.0
    for k in range(500):
        y = (3.0 if k * dt < 0.5 else 6.0) - 0.2 * u
        u_next = mpc.warm_up(y, r)              # applied from the next sample
        assert mpc.status == MpcStatus.WARMING_UP
        assert 0.0 <= u_next <= settings.F_cap and abs(u_next - u) <= settings.rate_limit * dt * (1 + 1e-12)
        u = u_next
    assert abs(y - r) < 1e-9 and abs(u - (6.0 - r) / 0.2) < 1e-8
    assert math.isfinite(mpc.warm_up(float("nan"), r)) and mpc.status == MpcStatus.INPUT_NOT_FINITE

    sampled = SampledMPC(small_model, settings)
    first = [sampled.step(k * dt, 3.0, r) for k in range(small_model.window.first)]
    assert sampled.status == MpcStatus.WARMING_UP
    assert np.allclose(first, 0.5 * 5.0 * np.arange(1, len(first) + 1))   # 50 * 0.01 * (3 - r) per sample
    off = SampledMPC(small_model, MpcSettings(horizon=0.2, n_moves=5, warmup_gain=0.0))
    assert all(off.step(k * dt, 3.0, r) == 0.0 for k in range(small_model.window.first))
    with pytest.raises(ValueError, match="warmup_gain"):
        MpcSettings(warmup_gain=-1.0).check(0.01)


@pytest.mark.parametrize("model_source", ["small", pytest.param("default", marks=pytest.mark.slow)])
def test_tracks_a_reference_step_on_the_surrogate(small_model, project_fmus, model_source):
    """Plant = model, started at rest (no task motion in the window): the torque follows
    a step of the reference with zero steady-state error (solver tolerance, 1e-6 N*m).
    The MPC learns a new command over task periods (it repeats last period's commands
    plus corrections; the error shrinks about 6x per period here), so each level is
    checked after ten."""
    model = small_model if model_source == "small" else default_time_invariant()
    # the horizon may not exceed one period (the MPC corrects last period's commands)
    mpc = SurrogateMPC(model, MpcSettings(horizon=0.3) if model_source == "small" else MpcSettings())
    A, B, C = model._A, model.B[:, 0], model.C[0]
    P = model.window.period
    x = np.zeros(model.nx)
    u_applied, ys = 0.0, []
    for k in range(20 * P):
        r = -2.0 if k < 10 * P else -5.0
        y = float(C @ x) + model.y_offset[0]
        ys.append(y)
        u_next = mpc.step(x, r)                 # decided now, applied from the next sample
        x = A @ x + B * (u_applied - model.u_offset[0])
        u_applied = u_next
        assert mpc.status == MpcStatus.OK
    ys = np.array(ys)
    assert np.max(np.abs(ys[9 * P:10 * P] + 2.0)) < 1e-6
    assert np.max(np.abs(ys[19 * P:] + 5.0)) < 1e-6


def test_disturbance_estimate_corrects_an_output_step_within_the_period():
    """Plant = the default surrogate's time-invariant fit, reference -5 N*m, and at 15 s a
    step of 0.5 N*m on the torque (a new load). Without the estimate the periodic window
    model takes the deviation to fade and corrects it one period later: rms error over
    the period after the step measured 0.209 N*m; with disturbance_gain 1 (DMC) 0.152
    N*m (0.73x, at horizon 0.3 and 0.5 s alike; 0.45x on the earlier rank-50 surrogate
    of the 60 s `sysid`). Asserted: below 0.85x. Both return to the reference (measured
    max |error| over the last second 1.7e-4 and 1.5e-4 N*m; asserted < 1e-3), every
    step solved. The estimate is the low-passed one-step error: d += K ((y - y_hat) - d)."""
    model = default_time_invariant()
    A, B, C = model._A, model.B[:, 0], model.C[0]
    P, step_at, n, r = model.window.period, 1500, 3000, -5.0
    rms = {}
    for gain in (0.0, 1.0):
        ctrl = SampledMPC(model, MpcSettings(disturbance_gain=gain, settle_ratio=0.0))
        x, u, errors = np.zeros(model.nx), 0.0, []
        for k in range(n):
            y = float(C @ x) + model.y_offset[0] + (0.5 if k >= step_at else 0.0)
            errors.append(y - r)
            u_next = ctrl.step(k * model.dt, y, r, (k / P) % 1.0)
            assert k <= model.window.first or ctrl.status == MpcStatus.OK
            x = A @ x + B * (u - model.u_offset[0])
            u = u_next
        e = np.array(errors)
        rms[gain] = float(np.sqrt(np.mean(e[step_at:step_at + P] ** 2)))
        assert np.max(np.abs(e[-100:])) < 1e-3, gain
    assert rms[1.0] < 0.85 * rms[0.0], rms
    est = SampledMPC(model, MpcSettings(disturbance_gain=0.5)).disturbance
    assert est.update(1.0, 0.5) == 0.25 and est.update(1.0, float("nan")) == 0.25   # no prediction: held
    with pytest.raises(ValueError, match="disturbance_gain"):
        MpcSettings(disturbance_gain=1.5).check(0.01)


def test_learning_schedule_settles_when_the_error_stops_falling_and_restarts_on_a_change():
    """Periods of 10 samples: an error falling 2x per period keeps the fast weights; one
    falling less than settle_ratio (0.8) settles; once settled, a period with more than
    2x the lowest settled rms restarts fast learning as soon as its squared sum passes
    that of a whole period at 2x (here within the period), and a new period starts."""
    sched = LearningSchedule(10, 0.8)
    levels = [1.0, 0.5, 0.25, 0.22]            # 0.5 and 0.25 fall 2x, 0.22 only by 0.88
    flags = [sched.update(e) for level in levels for e in [level] * 10]
    assert not any(flags[:30]) and flags[-1] and sched.settled_rms == pytest.approx(0.22, rel=1e-12)
    assert all(sched.update(0.3) for _ in range(10))        # 0.3 < 2 * 0.22: stays settled
    steps = [sched.update(1.0) for _ in range(10)]           # 1.0 > 2 * 0.22: fast again ...
    assert steps.index(False) == 1                           # ... at the 2nd sample (2 > 10 * 0.44^2)
    assert not sched.settled and sched.n == 8                # counting a new period from the 2nd sample
    for off in (LearningSchedule(10, 0.0), LearningSchedule(0, 0.8)):   # off; no period (no memory)
        assert not any(off.update(e) for e in np.repeat([1.0, 0.9, 0.9, 0.9], 10))
    with pytest.raises(ValueError, match="settle_ratio"):
        MpcSettings(settle_ratio=1.5).check(0.01)


def test_reference_step_after_settling_restarts_fast_learning(small_model):
    """Plant = model (noise free): the sampled controller settles once the error of a
    period stops falling (at the solver's precision), a reference step makes it learn
    fast again from the step's first sample, the new level is tracked with zero
    steady-state error (1e-6 N*m) and it settles again."""
    model, P = small_model, small_model.window.period
    ctrl = SampledMPC(model, MpcSettings(horizon=0.3))
    A, B, C = model._A, model.B[:, 0], model.C[0]
    x, u_applied, ys, settled = np.zeros(model.nx), 0.0, [], []
    step_at = 30 * P
    for k in range(60 * P):
        r = -2.0 if k < step_at else -5.0
        y = float(C @ x) + model.y_offset[0]
        u_next = ctrl.step(k * model.dt, y, r, (k / P) % 1.0)
        x = A @ x + B * (u_applied - model.u_offset[0])
        u_applied = u_next
        ys.append(y)
        settled.append(ctrl.settled)
    ys = np.array(ys)
    assert settled[step_at - 1] and not settled[step_at]
    assert np.max(np.abs(ys[step_at - P:step_at] + 2.0)) < 1e-6
    assert settled[-1] and np.max(np.abs(ys[-P:] + 5.0)) < 1e-6


@pytest.mark.parametrize("r, F_end", [(20.0, 0.0), (-60.0, 150.0)])
def test_unreachable_reference_saturates_without_solver_failure(project_fmus, capsys, r, F_end):
    """Plant = the default surrogate's time-invariant fit at rest, a reference the support cannot reach (above
    the unsupported torque: it would need pulling; below what F_cap gives): the command
    goes to the limit and stays there, every QP solved (status OK at every sample). With
    the force's bounds active on every move the QP is degenerate; qrqp failed on it from
    a warm and a cold start alike (the command then ramps to zero) before the first rate
    row became a bound and SOLVE_ATTEMPTS was added. The warm solves that fail on the way
    leave no trace on stderr (casadi prints the whole QP for each). Once saturated, each
    step starts from the saturated active set and solves with its first attempt."""
    model = default_time_invariant()
    # soft output bounds out of the way: with F_cap the torque would pass the default -30 N*m
    mpc = SurrogateMPC(model, MpcSettings(r_move=1e-5, r_period=1e-4, y_min=-100.0))
    solve, attempts = mpc.function, []
    mpc.function = lambda *args: attempts.append(1) or solve(*args)
    A, B = model._A, model.B[:, 0]
    P = model.window.period
    x, u_applied, us = np.zeros(model.nx), 0.0, []
    for k in range(3 * P):
        if k == 2 * P:
            attempts.clear()
        u_next = mpc.step(x, r)
        assert mpc.status == MpcStatus.OK, (k, mpc.status)
        x = A @ x + B * (u_applied - model.u_offset[0])
        u_applied = u_next
        us.append(u_next)
    assert np.all(np.array(us[-P:]) == F_end)
    assert len(attempts) == P                      # one solve per step in the last period
    assert capsys.readouterr().err == ""


def test_horizon_longer_than_the_period_is_refused(small_model):
    with pytest.raises(ValueError, match="horizon 0.5 s .* longer than the model's period"):
        SurrogateMPC(small_model, MpcSettings(horizon=0.5))


def test_period_term_has_no_effect_without_a_period():
    """A window model without a period has no memory of last period's commands: the
    default r_period must neither fail nor change a single command."""
    data = IOData(np.clip(20 + 15 * np.sign(np.sin(np.arange(2000) * 0.37)), 0, 150),
                  np.sin(np.arange(2000) * 0.05), 0.01)
    flat = DelayDMDc(q=8, p=8).fit(data).model
    assert flat.window.period == 0
    runs = []
    for r_period in (0.0, 1e-3):
        mpc = SurrogateMPC(flat, MpcSettings(horizon=0.2, n_moves=5, r_period=r_period))
        x = np.zeros(flat.nx)
        runs.append([mpc.step(x + 0.1 * k, -2.0) for k in range(20)])
    assert runs[0] == runs[1]


def test_smoothed_history_keeps_ramps_and_cuts_noise():
    """The periodic memory's low-pass (binomial, half-width m): unit DC gain, symmetric,
    so a ramp passes unchanged (to rounding, 1e-12); white noise keeps sum(w^2) of its
    variance (0.196 for m = 4; 10 % tolerance for 20000 samples); the newest m samples stay raw."""
    m = 4
    w = binomial_kernel(m)
    assert sum(w) == 1.0 and w == w[::-1]
    h = SmoothedHistory(keep=100, m=m)
    for k in range(150):
        h.push(0.5 * k - 3.0)
    assert np.allclose(h.smooth, h.raw, rtol=0, atol=1e-12)
    rng = np.random.default_rng(0)
    h = SmoothedHistory(keep=20000, m=m)
    noise = rng.normal(size=20000)
    for x in noise:
        h.push(float(x))
    assert h.smooth[-m:] == h.raw[-m:]
    ratio = np.var(h.smooth[m:-m]) / np.var(noise)
    assert abs(ratio - sum(x * x for x in w)) < 0.1 * sum(x * x for x in w)


def test_memory_smoothing_keeps_measurement_noise_from_being_injected(project_fmus):
    """Plant = the default surrogate's time-invariant fit, at rest, measured with white
    noise: without the low-pass the periodic memory predicts last period's noise to repeat and the MPC
    pushes it into the true torque; with m = 8 the true torque varies clearly less:
    measured 0.60x (0.61x with seed 2; m = 4: 0.69x), asserted < 0.9x. Both runs see the
    same noise, so the ratio varies far less than the std estimates over 1200 samples."""
    model = default_time_invariant()
    A, B, C = model._A, model.B[:, 0], model.C[0]
    stds = {}
    for m in (0, 8):
        rng = np.random.default_rng(1)
        ctrl = SampledMPC(model, MpcSettings(memory_smoothing=m))
        x, u, ys = np.zeros(model.nx), 0.0, []
        for k in range(2500):
            y = float(C @ x) + model.y_offset[0]
            ys.append(y)
            u_next = ctrl.step(k * model.dt, y + 0.05 * rng.normal(), -5.0, (k / model.window.period) % 1.0)
            x = A @ x + B * (u - model.u_offset[0])
            u = u_next
        stds[m] = np.std(ys[1300:])
    assert stds[8] < 0.9 * stds[0], stds


def test_best_constant_reference():
    m = np.array([-1.0, 3.0, 10.0, 2.0])
    assert best_constant_reference(m, 0.2, 150.0) == pytest.approx(0.5 * ((10 - 30) + -1.0))
    # force range too small: the level that leaves the least variance
    c = best_constant_reference(m, 0.2, 20.0)
    assert -1.0 < c < 10.0


@pytest.mark.parametrize("t0", [0.0, 1e4, 1e6])
def test_sample_clock_fires_every_period_however_long_the_run(t0):
    """A 10 ms controller stepped at 1 ms by a master (t = t0 + n h) for 200 s: it
    decides at every 10th step and only there. A running sum of the period drifted
    and, from 91.69 s on (from 0.46 s at t0 = 1e4 s), fired on two consecutive steps
    (blocks of 1 and 9 fast samples), which destabilised the MPC."""
    clock = SampleClock(0.01, t0)
    due = [n for n in range(200_000) if clock.due(t0 + n * 1e-3)]
    assert due == list(range(0, 200_000, 10))


def test_sample_clock_after_a_long_step():
    """A master step longer than the period passes instants: the next decision is at
    the first instant after it, not a burst of the missed ones."""
    clock = SampleClock(0.01, 0.0)
    assert clock.due(0.0) and not clock.due(0.005)
    assert clock.due(0.037)               # passed 0.01, 0.02, 0.03
    assert not clock.due(0.039) and clock.due(0.04)
    with pytest.raises(ValueError, match="sample period"):
        SampleClock(0.0)


@pytest.mark.parametrize("fmu", ["Controller", "ControllerC"])
def test_controller_fmus_decide_at_every_sample_instant(project_fmus, fmu):
    """Both controller FMUs, started at t0 = 1e4 s (where a summed clock goes wrong
    within a second) and stepped at 1 ms: after the warm-up, solve_time changes at
    every 10th step (a new solve: a new wall time) and nowhere else."""
    from harness import FmuHarness
    t0, h, n_steps = 1e4, 1e-3, 9000
    dut = FmuHarness(project_fmus / f"{fmu}.fmu", ["M1_meas", "M1_ref", "phase"], ["solve_time", "status"],
                     {"M1_ref": -4.0}, start=t0, stop=t0 + 10.0)
    changed, last = [], dut.out()["solve_time"]
    for n in range(n_steps):
        dut.t = t0 + n * h
        y = dut.step(h, M1_meas=-4.0 + math.sin(2 * math.pi * n * h), phase=(n * h / 6.0) % 1.0)
        if y["solve_time"] != last:
            changed.append(n)
        last = y["solve_time"]
    dut.close()
    solving = [n for n in range(changed[0], n_steps, 10)]    # from the first solve after the warm-up
    assert changed[0] % 10 == 0 and changed[0] * h < 7.0
    assert set(changed) <= set(solving) and len(changed) >= 0.95 * len(solving), \
        sorted(set(changed) - set(solving))[:5]


def mpc_with_controller_c(project_fmus, name: str = "mpc") -> str:
    """A shipped `mpc` scenario with ControllerC in the Controller slot, runnable from anywhere."""
    return ((ROOT / "cosim" / "scenarios" / f"{name}.toml").read_text()
            .replace('"../systems/teststand.toml"', f'"{ROOT}/cosim/systems/teststand.toml"')
            .replace('"../../build/fmus/Controller.fmu"', f'"{project_fmus}/ControllerC.fmu"'))


def cycle_stds(result, t_from: float = 12.0, period: float = 6.0) -> np.ndarray:
    """M1 std over each whole task cycle from t_from."""
    t = result["time"]
    return np.array([np.std(result["Task.M1"][(t >= c - 1e-9) & (t < c + period - 1e-9)])
                     for c in np.arange(t_from, t[-1] - period + 1e-6, period)])


IDENTITY_STOP = 20.0   # s: past the warm-up (6.5 s) and two task periods of MPC steps, fallbacks included


def mpc_variant(tmp_path, file: str, body: str) -> Path:
    """A scenario inheriting the shipped `mpc` (base =), with `body` added."""
    return write_toml(tmp_path / file, f'[scenario]\nbase = "{ROOT}/cosim/scenarios/mpc.toml"\n'
                                       f'name = "{Path(file).stem}"\n{body}\n')


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["", '"Task.t_start" = 1.5', "[shared]\ntask_period = 6.6"])
def test_python_and_c_controllers_give_the_same_commands(project_fmus, tmp_path, variant):
    """`mpc` (the stand's sensor, the task phase from Task.phase) with the Python Controller
    and with ControllerC in its slot, over the first 20 s, as shipped, with the task started
    1.5 s late and with a 6.6 s task period (the phase-indexed memory interpolating between
    samples): the same force commands within 1e-6 N (measured 0.0), the same statuses and
    learning states, and every command within the cobot's cap."""
    from cosim.runner import run_scenario
    body = f"stop = {IDENTITY_STOP}\n" + ("[parameters]\n" + variant if variant.startswith('"') else variant)
    py = mpc_variant(tmp_path, "py.toml", body)
    c = write_toml(tmp_path / "c.toml", f'[scenario]\nbase = "{py}"\nname = "c"\n[components]\n'
                                        f'Controller = {{ fmu = "{project_fmus}/ControllerC.fmu", step = 0.001 }}\n')
    s_py, r_py = run_scenario(py, None)
    s_c, r_c = run_scenario(c, None)
    assert s_py["complete"] and s_c["complete"] and r_py["time"][-1] == pytest.approx(IDENTITY_STOP, abs=0.01)
    assert np.max(np.abs(r_py["Controller.F_cmd"] - r_c["Controller.F_cmd"])) <= 1e-6
    assert np.array_equal(r_py["Controller.status"], r_c["Controller.status"])
    assert np.array_equal(r_py["Controller.settled"], r_c["Controller.settled"])
    assert 0 in r_py["Controller.status"]                        # the MPC itself commanded, not only the warm-up
    F = r_py["Controller.F_cmd"]
    assert np.all((F >= 0.0) & (F <= 150.0))          # the cobot's cap, whatever the solver did


UNSUPPORTED_M1_STD = 6.49   # N*m, `unsupported` over whole cycles (bench/bench_mpc.py prints it)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mpc", "mpc_ideal"])
def test_the_mpc_supports_the_task_while_the_arm_keeps_to_its_path(project_fmus, name):
    """`mpc` (the stand's sensor) and `mpc_ideal` as shipped, 60 s, metrics over 12-60 s:
    the issue's goals, which the runs are deterministic enough to assert as bounds: M1 std
    <= 0.03 N*m and below 1 % of the unsupported arm's; the task carried out: hand-path
    error RMS <= 2 mm and max <= 6 mm, phi1 tracking RMS <= 0.3 deg (the servo's support
    feed-forward); commands in [0, 150] N, the contact force within the cobot's 2000 N/s."""
    from cosim.runner import run_scenario
    s, r = run_scenario(name, None)
    m = s["metrics"]
    assert s["complete"]
    assert m["M1_std_Nm"] <= 0.03 and m["M1_std_Nm"] < 0.01 * UNSUPPORTED_M1_STD, (m["M1_std_Nm"], cycle_stds(r))
    assert m["hand_tracking_rms_m"] <= 2e-3 and m["hand_tracking_max_m"] <= 6e-3, m
    assert m["phi1_tracking_rms_deg"] <= 0.3, m
    F = r["Controller.F_cmd"]
    assert np.all(np.isfinite(F)) and np.all((F >= 0.0) & (F <= 150.0))
    dF = np.diff(r["Cobot.F_sup"]) / np.diff(r["time"])
    assert np.max(np.abs(dF)) <= 2000.0 * (1 + 1e-9)


@pytest.mark.slow
def test_the_mpc_follows_a_task_started_late(project_fmus, tmp_path):
    """The task started 3 s after the controller (Task.t_start; the lower pose held before):
    the MPC takes the phase from Task.phase, so it warms up until a whole task cycle (and its
    window) has been seen, i.e. not before 3 + 6.5 s, and then holds M1 as well as with the
    task started at 0: M1 std over 12-60 s within 1.2x of `mpc`'s (the issue's goal)."""
    from cosim.runner import run_scenario
    s0, _ = run_scenario("mpc", None)
    s3, r3 = run_scenario(mpc_variant(tmp_path, "late.toml", '[parameters]\n"Task.t_start" = 3.0'), None)
    first_mpc = r3["time"][np.argmax(r3["Controller.status"] == 0)]
    assert 3.0 + 6.5 - 0.02 <= first_mpc <= 3.0 + 6.5 + 0.5, first_mpc
    assert r3["Task.phase"][r3["time"] < 3.0].max() == 0.0
    assert s3["metrics"]["M1_std_Nm"] <= 1.2 * s0["metrics"]["M1_std_Nm"], (s3["metrics"]["M1_std_Nm"],
                                                                              s0["metrics"]["M1_std_Nm"])


def both_controllers_agree(project_fmus, n: int, parameters: dict, phase_valid=None):
    """Controller and ControllerC fed the first n samples of the identification run's torque
    (open loop, 1 ms steps, the task phase at a 6 s period; phase_valid(k) as that input if
    given), with M1_ref = -3 N*m, warmup_gain 50 and `parameters`: the same commands (1e-6 N)
    and statuses. Returns the Python controller's (F_cmd, status)."""
    from fmpy.util import read_csv
    from harness import FmuHarness
    m1 = read_csv(MODEL_DATA)["Task.M1_meas"][:n]
    inputs = ["M1_meas", "phase"] + (["phase_valid"] if phase_valid else [])
    runs = {}
    for fmu in ("Controller", "ControllerC"):
        dut = FmuHarness(project_fmus / f"{fmu}.fmu", inputs, ["F_cmd", "status"],
                         {"M1_ref": -3.0, "warmup_gain": 50.0, **parameters}, stop=20.0)
        outs = []
        for k, y in enumerate(m1):
            u = {"M1_meas": float(y), "phase": (k * 1e-3 / 6.0) % 1.0}
            if phase_valid:
                u["phase_valid"] = phase_valid(k)
            outs.append(dut.step(1e-3, **u))
        dut.close()
        runs[fmu] = (np.array([o["F_cmd"] for o in outs]), np.array([o["status"] for o in outs]))
    (F_py, s_py), (F_c, s_c) = runs["Controller"], runs["ControllerC"]
    assert np.max(np.abs(F_py - F_c)) <= 1e-6
    assert np.array_equal(s_py, s_c)
    return F_py, s_py


@pytest.mark.parametrize("max_attempts, disturbance_gain, r_move, all_fail",
                         [(8, 0.0, 1e-6, False), (2, 0.0, 1e-6, True), (8, 1.0, 1e-9, True)])
def test_python_and_c_controllers_agree_through_fallback_solves(project_fmus, max_attempts, disturbance_gain, r_move,
                                                               all_fail):
    """Fed the identification run's measured torque (open loop) with M1_ref = -3 N*m and
    warmup_gain 50, the support saturates and the warm solve fails at times: with 2 attempts,
    and with r_move = 1e-9 and the disturbance estimate, some steps fail altogether (status 2).
    Both controller FMUs give the same commands (1e-6 N) and statuses over these 15 s:
    ControllerC tries the same attempts in the same order, with the same checks, and
    stops after as many (max_attempts 2: more steps fail altogether), and estimates the
    output disturbance alike (disturbance_gain 1: the estimate is held across the failed
    steps)."""
    F_py, s_py = both_controllers_agree(project_fmus, 15000, {"r_move": r_move, "max_attempts": max_attempts,
                                                              "disturbance_gain": disturbance_gain})
    assert not all_fail or 2 in s_py       # the path where every attempt fails is covered too


def test_python_and_c_controllers_agree_while_the_phase_is_not_valid(project_fmus):
    """Fed the identification run's torque with the task phase, and the phase flagged not valid
    (phase_valid = 0, as Lidar.phase_valid when the rig loses the arm) from 8 s to 9 s, once the
    MPC runs: both controller FMUs ramp the command to zero with status 5 alike, warm up again
    until their memory holds a cycle and a window of valid phases (9 s + 6.5 s) and run the MPC
    after that: the same commands (1e-6 N) and statuses."""
    F_py, s_py = both_controllers_agree(project_fmus, 17000, {}, phase_valid=lambda k: 0 if 8000 <= k < 9000 else 1)
    lost = slice(8000, 9000)
    assert np.all(s_py[lost][1:] == 5) and 0 in s_py[:8000]
    assert np.all(s_py[9010:15400] == 1) and 0 in s_py[15600:]
    assert np.all(np.diff(F_py[lost]) <= 1e-12) and F_py[8990] < F_py[7990]   # ramping down, never up


@pytest.mark.slow     # a second ControllerC build (fmpy's cmake)
def test_controller_c_sources(project_fmus, tmp_path):
    """C99 with -Wall -Wextra -Werror -pedantic; no heap or file use outside instantiation;
    fmpy rebuilds the binary from the FMU's sources alone, and the rebuilt FMU runs."""
    import fmpy
    from fmpy.build import build_platform_binary
    unzip = tmp_path / "c"
    with zipfile.ZipFile(project_fmus / "ControllerC.fmu") as z:
        z.extractall(unzip)
    from fmus.controllerc.build import C_SOURCES
    src = unzip / "sources"
    hdr = f"{fmpy.__path__[0]}/c-code"
    for name in C_SOURCES:
        p = subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-fsyntax-only", "-I",
                            str(src), "-I", hdr, str(src / name)], capture_output=True, text=True)
        assert p.returncode == 0, p.stderr
    code = "".join((src / name).read_text() for name in ("fmi2_layer.c", "controller.c", "mpc_step.c"))
    assert not re.search(r"\b(malloc|calloc|realloc|fopen|fwrite|fprintf|FILE)\b", code)
    (unzip / "binaries" / "linux64" / "ControllerC.so").unlink()
    build_platform_binary(unzip)
    assert (unzip / "binaries" / "linux64" / "ControllerC.so").exists()
    res = fmpy.simulate_fmu(str(unzip), stop_time=0.5, step_size=0.001, output_interval=0.01,
                            start_values={"M1_ref": -2.0})
    # warming up (6.5 s of history needed): the integral feedback on M1_meas (0) - M1_ref (-2)
    # adds warmup_gain * 0.01 s * 2 N*m per sample (2 N at the default gain: 100 N after 0.5 s)
    assert np.all(res["status"] == 1)
    n_samples = int(np.sum(np.diff(res["F_cmd"]) > 0))
    per_sample = MpcSettings().warmup_gain * 0.01 * 2.0
    assert n_samples >= 45 and np.allclose(np.diff(res["F_cmd"])[np.diff(res["F_cmd"]) > 0], per_sample, atol=1e-9)


def test_controller_c_sources_are_generated_alike_on_every_run(project_fmus, tmp_path):
    """The generated sources (the casadi QP, mpc_config.h) are the same bytes when generated
    again in another process as in the built FMU, and the header's tables follow the one
    declaration of the settings and the QP's parameter layout."""
    from fmus.controllerc.build import write_sources
    from models.mpc import WEIGHTS
    guid = write_sources(MODEL, tmp_path / "again")
    with zipfile.ZipFile(project_fmus / "ControllerC.fmu") as z:
        shipped = {n[len("sources/"):]: z.read(n) for n in z.namelist() if n.startswith("sources/")}
    assert sorted(shipped) == sorted(p.name for p in (tmp_path / "again").iterdir())
    for name, data in shipped.items():
        assert (tmp_path / "again" / name).read_bytes() == data, name
    header = shipped["mpc_config.h"].decode()
    assert f'#define MODEL_GUID "{guid}"' in header
    assert f"enum {{ {', '.join(f'W_{n}' for n in WEIGHTS)}, N_W }};" in header
    for spec in MpcSettings.table():
        if spec.port and spec.valid is not None:
            assert f"{{VR_{spec.port}, " in header.split("SETTING_RANGE[]")[1].split(";")[0], spec.name
    assert "{VR_M1_min, VR_M1_max}" in header and "#define W_SLACK " in header


FMI_CALLS = {   # every FMI 2.0 co-simulation function that takes an instance, with arguments after it
    "fmi2SetDebugLogging": (0, 0, None), "fmi2SetupExperiment": (0, 0.0, 0.0, 0, 1.0),
    "fmi2EnterInitializationMode": (), "fmi2ExitInitializationMode": (), "fmi2Terminate": (), "fmi2Reset": (),
    "fmi2GetReal": (None, 0, None), "fmi2GetInteger": (None, 0, None), "fmi2GetBoolean": (None, 0, None),
    "fmi2GetString": (None, 0, None), "fmi2SetReal": (None, 0, None), "fmi2SetInteger": (None, 0, None),
    "fmi2SetBoolean": (None, 0, None), "fmi2SetString": (None, 0, None), "fmi2DoStep": (0.0, 0.001, 1),
    "fmi2CancelStep": (), "fmi2GetFMUstate": (None,), "fmi2SetFMUstate": (None,), "fmi2FreeFMUstate": (None,),
    "fmi2SerializedFMUstateSize": (None, None), "fmi2SerializeFMUstate": (None, None, 0),
    "fmi2DeSerializeFMUstate": (None, 0, None), "fmi2GetDirectionalDerivative": (None, 0, None, 0, None, None),
    "fmi2SetRealInputDerivatives": (None, 0, None, None), "fmi2GetRealOutputDerivatives": (None, 0, None, None),
    "fmi2GetStatus": (0, None), "fmi2GetRealStatus": (0, None), "fmi2GetIntegerStatus": (0, None),
    "fmi2GetBooleanStatus": (0, None), "fmi2GetStringStatus": (0, None)}


def test_controller_c_checks_the_instance_the_state_and_the_arrays_of_every_call(project_fmus):
    """A NULL instance: fmi2Error from every function. A call the instance's state does not
    allow, or NULL arrays: fmi2Error and a log line naming the function; the instance is then
    in the error state, where only getting values, fmi2Reset and fmi2FreeInstance work."""
    import ctypes

    from cosim.components import Component

    def c_arg(a):   # doubles as doubles, integers as size_t (wide enough for every integer argument)
        return ctypes.c_double(a) if isinstance(a, float) else ctypes.c_size_t(a) if isinstance(a, int) else a
    c = Component("c_checks", project_fmus / "ControllerC.fmu")
    c.instantiate()
    lib = ctypes.CDLL(str(Path(c.fmu.unzipDirectory) / "binaries" / "linux64" / "ControllerC.so"))
    for name, args in FMI_CALLS.items():
        f = getattr(lib, name)
        f.restype = ctypes.c_int
        f.argtypes = None
        assert f(None, *map(c_arg, args)) == 3, name       # fmi2Error
    inst = ctypes.c_void_p(c.fmu.component)

    def call(name, *args):
        f = getattr(lib, name)
        return f(inst, *map(c_arg, args))

    vr = (ctypes.c_uint * 1)(0)
    assert call("fmi2DoStep", 0.0, 0.001, 1) == 3 and "fmi2DoStep is not allowed in state instantiated" in c.log[-1]
    assert call("fmi2SetupExperiment", 0, 0.0, 0.0, 0, 1.0) == 3 and "state error" in c.log[-1]
    f_cmd, out = (ctypes.c_uint * 1)(c.variables["F_cmd"].vr), (ctypes.c_double * 1)()
    assert call("fmi2GetReal", f_cmd, 1, out) == 0           # the error state: values may be read
    assert call("fmi2Reset") == 0                          # back to instantiated
    assert call("fmi2SetReal", None, 1, None) == 3 and "fmi2SetReal: vr is NULL" in c.log[-1]
    assert call("fmi2Reset") == 0
    assert call("fmi2GetReal", vr, 1, (ctypes.c_double * 1)()) == 3 and "not allowed in state instantiated" in c.log[-1]
    assert call("fmi2Reset") == 0
    assert call("fmi2SetupExperiment", 0, 0.0, 0.0, 0, 1.0) == 0
    assert call("fmi2EnterInitializationMode") == 0 and call("fmi2ExitInitializationMode") == 0
    value = (ctypes.c_double * 1)(0.5)
    horizon = (ctypes.c_uint * 1)(c.variables["horizon"].vr)
    assert call("fmi2SetReal", horizon, 1, value) == 3 and "horizon cannot be set now" in c.log[-1]
    assert call("fmi2DoStep", 0.0, 0.001, 1) == 3 and "state error" in c.log[-1]
    assert call("fmi2Reset") == 0
    c.terminate_and_free()


def test_controller_c_allocates_only_at_instantiation(project_fmus):
    """Counting the environment's allocator: no call after fmi2Instantiate."""
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import calloc, free
    from fmpy.fmi2 import (
        FMU2Slave,
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )
    calls = {"alloc": 0}

    def alloc(n, size):
        calls["alloc"] += 1
        return calloc(n, size)

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda *a: None)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(alloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    fmu_path = str(project_fmus / "ControllerC.fmu")
    md = read_model_description(fmu_path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu_path), modelIdentifier="ControllerC",
                    instanceName="c")
    fmu.instantiate(callbacks=cb)
    after_instantiate = calls["alloc"]
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    vr = {v.name: v.valueReference for v in md.modelVariables}
    rng = np.random.default_rng(1)
    for k in range(12000):          # past the 6.5 s warm-up, so the QP runs
        fmu.setReal([vr["M1_meas"], vr["phase"]],
                    [float(-4 + 5 * np.sin(2 * np.pi * k / 6000) + 0.05 * rng.normal()), (k / 6000) % 1.0])
        fmu.doStep(k * 0.001, 0.001)
    status = fmu.getInteger([vr["status"]])[0]
    F = fmu.getReal([vr["F_cmd"]])[0]
    fmu.terminate()
    fmu.freeInstance()
    assert after_instantiate > 0 and calls["alloc"] == after_instantiate
    assert status == 0 and 0.0 <= F <= 150.0


def assert_both_controllers_refuse(project_fmus, name, value):
    """SampledMPC raises a ValueError naming `name`; ControllerC fails its initialisation."""
    from cosim.components import Component, FMUError
    with pytest.raises(ValueError, match=name):
        SampledMPC(load_model(MODEL), MpcSettings(**{name: value}))
    c = Component("c", project_fmus / "ControllerC.fmu")
    c.instantiate()
    c.setup_experiment(0.0, 1.0)
    c.enter_initialization()
    c.set_value(name, value)
    with pytest.raises(FMUError):
        c.exit_initialization()
    c.terminate_and_free()


@pytest.mark.parametrize("name, value", [("memory_smoothing", -1), ("memory_smoothing", 17),
                                         ("max_attempts", 0), ("max_attempts", 9)])
def test_integer_settings_out_of_range_are_refused(project_fmus, name, value):
    """Both controllers refuse a filter half-width outside 0..16 (ControllerC's kernel
    buffer is fixed) and a number of solve attempts outside 1..8 (SOLVE_ATTEMPTS) at
    initialisation; the Python one names the parameter."""
    assert_both_controllers_refuse(project_fmus, name, value)


@pytest.mark.parametrize("name, value", [("settle_ratio", 1.5), ("settle_ratio", -0.1),
                                         ("r_move_settled", -1e-3), ("r_period_settled", -1e-3),
                                         ("disturbance_gain", 1.5), ("disturbance_gain", -0.1)])
def test_learning_settings_out_of_range_are_refused(project_fmus, name, value):
    """A settle ratio or disturbance gain outside 0..1, or a negative settled weight, is
    refused at initialisation by both controllers (the Python one names the parameter)."""
    assert_both_controllers_refuse(project_fmus, name, value)


# -- phase-segmented surrogates (delay DMDc --segments): the Python controller only -------------

def periodically_varying_plant(P=40, K=4):
    """A first-order plant whose pole and gain change over the task period (4 segments),
    plus a periodic task torque; the support lowers the torque in every segment."""
    a, b = np.array([0.6, 0.7, 0.65, 0.55]), np.array([-0.05, -0.04, -0.06, -0.045])

    def step(x, u, k):
        s = (k % P) * K // P
        return a[s] * x + b[s] * u
    return step, (lambda k: np.sin(2 * np.pi * k / P))


def test_phase_segmented_surrogate_learns_a_periodically_varying_plant_in_few_periods():
    """Identified (noise-free) with 4 phase segments, the surrogate is the plant itself;
    time-invariant, it is off by the variation. In closed loop (move and period weights
    near 0, so only the model limits the learning), M1_ref = -4 N*m: the segmented MPC
    is at the reference after 3 periods (measured max error 4.0e-7 N*m over the 4th;
    asserted < 1e-5), the time-invariant one still 3.4e-2 off (asserted > 1e-3), and
    both end at zero steady-state error (measured 3.6e-7 / 4.2e-7; asserted < 1e-5)."""
    P = 40
    plant, task = periodically_varying_plant(P)
    rng = np.random.default_rng(3)
    n = 4000
    u = np.where(rng.random(n) < 0.5, 10.0, 50.0)
    x = np.zeros(n)
    for k in range(n - 1):
        x[k + 1] = plant(x[k], u[k], k)
    data = IOData(u, x + task(np.arange(n)), 0.01)
    error = {}
    for segments in (4, 0):
        model = DelayDMDc(q=2, p=2, period=P, rank=4, center=False, segments=segments).fit(data).model
        ctrl = SampledMPC(model, MpcSettings(horizon=0.3, r_move=1e-9, r_period=1e-6, settle_ratio=0.0))
        xs, u_applied, e = 0.0, 0.0, []
        for k in range(20 * P):
            y = xs + task(k)
            e.append(abs(y + 4.0))
            u_next = ctrl.step(k * model.dt, y, -4.0, (k / P) % 1.0)
            assert k <= model.window.first or ctrl.status == MpcStatus.OK
            xs, u_applied = plant(xs, u_applied, k), u_next
        error[segments] = np.array(e)
    assert np.max(error[4][3 * P:4 * P]) < 1e-5 and np.max(error[0][3 * P:4 * P]) > 1e-3
    assert np.max(error[4][-P:]) < 1e-5 and np.max(error[0][-P:]) < 1e-5


def segmented_copy(model, K: int):
    """The model with K phase segments that all have its time-invariant dynamics."""
    from models.sysid.delay_dmdc import DelayDMDcModel
    e = model.extras
    return DelayDMDcModel(model.A, model.B, model.C, model.D, model.dt, window=model.window, lift=e["lift"],
                       project=e["project"], Xi_A=e["Xi_A"], Xi_B=e["Xi_B"],
                       Xi_A_segments=np.repeat(e["Xi_A"][None], K, 0), Xi_B_segments=np.repeat(e["Xi_B"][None], K, 0),
                       meta={**model.meta, "segments": K, "phase_origin_s": 0.0}, u_offset=model.u_offset,
                       y_offset=model.y_offset)


def test_phase_path_with_equal_segments_gives_the_time_invariant_commands(project_fmus):
    """The QP of a segmented surrogate (the phase's prediction as the step Function's
    inputs, on the reduced state) is the same problem as the time-invariant one when all
    segments are equal: the default surrogate in closed loop with itself, a periodic
    torque on top, the disturbance estimate on. The commands agree to round-off
    (measured 2e-13 N over 20 s; asserted 1e-9 N)."""
    model = default_time_invariant()
    for source in ("clock", "input"):
        fixed = SampledMPC(model, MpcSettings(disturbance_gain=1.0, phase_source=source))
        phased = SampledMPC(segmented_copy(model, 6), MpcSettings(disturbance_gain=1.0, phase_source=source))
        assert phased.mpc.phased and not fixed.mpc.phased
        A, B, C = model._A, model.B[:, 0], model.C[0]
        x, diff, n_ok = np.zeros(model.nx), 0.0, 0
        for k in range(2000):
            y = float(C @ x) + 2.0 * np.sin(2 * np.pi * k / 600)
            u = fixed.step(k * model.dt, y, -3.0, (k / 600) % 1.0)
            diff = max(diff, abs(u - phased.step(k * model.dt, y, -3.0, (k / 600) % 1.0)))
            n_ok += fixed.status == MpcStatus.OK
            x = A @ x + B * u
        assert n_ok > 1000 and diff < 1e-9, (source, n_ok, diff)


@pytest.mark.slow     # identifies a surrogate and builds a ControllerC from it
def test_both_controller_fmus_run_a_phase_segmented_surrogate_alike(project_fmus, tmp_path):
    """A surrogate with 6 phase segments identified from the `sysid` run: the Controller
    FMU given it as model_file, and a ControllerC built from it (the per-phase tables
    compiled in), fed 8 s of measured torque, give the commands of SampledMPC in-process
    (the phase counted from the FMU's time as from the training data's): measured 0.0 N
    for both over 20 s; asserted 1e-9 N and 1e-6 N."""
    from fmpy.util import read_csv
    from harness import FmuHarness

    from fmus.controllerc.build import build_controller_c
    from models.sysid import load_csv
    data = load_csv(MODEL_DATA, ["Cobot.F_demand"],
                    ["Task.M1_meas"]).resampled(0.01)
    path = DelayDMDc(q=50, p=50, period=600, rank=50, segments=6).fit(data).model.save(tmp_path / "segmented.npz")
    model = load_model(path)
    assert model.meta["phase_origin_s"] == pytest.approx(0.01)
    m1 = read_csv(MODEL_DATA)["Task.M1_meas"][:8000]
    ref = SampledMPC(model, MpcSettings())
    F_ref = [ref.step(k * 1e-3, float(y), -3.0, (k * 1e-3 / 6.0) % 1.0) for k, y in enumerate(m1)]
    fmus = {"Controller": (project_fmus / "Controller.fmu", {"model_file": str(path)}),
            "ControllerC": (build_controller_c(path, tmp_path / "c"), {})}
    for name, (fmu, parameters) in fmus.items():
        dut = FmuHarness(fmu, ["M1_meas", "phase"], ["F_cmd", "status"], {"M1_ref": -3.0, **parameters}, stop=10.0)
        outs = [dut.step(1e-3, M1_meas=float(y), phase=(k * 1e-3 / 6.0) % 1.0) for k, y in enumerate(m1)]
        dut.close()
        statuses = [o["status"] for o in outs]
        assert statuses.count(0) > 1000 and set(statuses) <= {0, 1}, name
        diff = np.max(np.abs(np.array([o["F_cmd"] for o in outs]) - np.array(F_ref)))
        assert diff < (1e-9 if name == "Controller" else 1e-6), (name, diff)


def test_controller_c_guid_follows_the_model_not_its_fit_time(tmp_path, small_model):
    """ControllerC's GUID comes from the model's arrays and meta, without the fit time and the
    training file's path: the same surrogate identified again gives the same GUID."""
    import numpy as np

    from fmus.controllerc.build import model_digest
    from models.sysid import load_model
    a = small_model.save(tmp_path / "a.npz")
    copy = load_model(a)                      # the fixture is shared: change a copy
    copy.meta = {**copy.meta, "fit_time_s": 123.0, "training_data": "/elsewhere/x.csv"}
    b = copy.save(tmp_path / "b.npz")
    assert model_digest(a) == model_digest(b)
    copy.B = np.nextafter(copy.B, np.inf)     # the least change of one array
    c = copy.save(tmp_path / "c.npz")
    assert model_digest(c) != model_digest(a)
