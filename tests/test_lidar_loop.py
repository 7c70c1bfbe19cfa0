"""The LiDAR rig in the loop: publication after the processing time, the pose predicted
to every step, the task phase from the observed pose, the fallback with all sensors dead."""
import math

import numpy as np
import pytest
from harness import FmuHarness

from models.lidar.observer import RigObserver
from models.lidar.pipeline import LidarPipeline, SimulatedRig
from models.lidar.predictor import PosePredictor
from models.lidar.rig import Rig, layout
from models.mpc import MpcSettings, MpcStatus, SampledMPC
from models.phase_estimator import PhaseEstimator, PhaseSettings, PhaseStatus
from models.task import TaskTrajectory, lower_pose

DT = 1e-3


def observer(processing_time=0.010):
    rig = Rig(layout(8), noise_sigma=0.005, seed=7)
    pipe = LidarPipeline(SimulatedRig(rig), {"geometry": rig.geo}, processing_time)
    return RigObserver(pipe, PosePredictor(), PhaseEstimator(PhaseSettings(period=6.0)), rig.geo)


def test_estimates_are_published_after_the_processing_time():
    """A frame's estimate appears processing_time after its last shot (at the first step end
    at or after it), and `latency` is the data's age then: last shot - mean shot time +
    processing time, to within a step."""
    obs = observer(processing_time=0.012)
    last_shot = 7 / 8 / 30.0                          # sensor 7 of 8 fires at 7/8 of the frame
    published = []
    for k in range(60):
        r = obs.step(k * DT, DT, 0.4, 0.9)
        if r.published:
            published.append((k * DT + DT, r.latency, r.estimate.t_ref))
    t_pub, latency, t_ref = published[0]
    assert t_pub == pytest.approx(last_shot + 0.012, abs=DT + 1e-9)
    assert t_ref == pytest.approx(np.mean([s.trigger_offset for s in layout(8)]), abs=DT)
    assert latency == pytest.approx(t_pub - t_ref, abs=1e-12) and latency > 0.012 + (last_shot - t_ref) - DT


def test_prediction_to_every_step_on_the_task_lift():
    """The task's own lift (minimum jerk, 2.84 rad in 2 s) watched by 8 sensors, 5 mm noise:
    compared with the truth at every 1 ms step after the filter's first 0.2 s, the predicted
    angles are within the issue's goal (RMS 0.5 deg, max 2 deg); the held frame estimate,
    up to 48 ms old, is not (a check that the prediction is what makes the difference);
    every output is finite and the stated uncertainty is of the size of the error."""
    traj = TaskTrajectory(lower_pose(), period=6.0)
    obs = observer()
    err, held, std = [], [], []
    for k in range(1000, 2300):                       # 1.0 s .. 2.3 s: rest, then the lift's fast part
        t = k * DT
        q = traj.at(t).q
        r = obs.step(t, DT, *q)
        assert all(math.isfinite(v) for v in (*r.phi_pred, *r.dphi_pred, *r.std_pred, *r.hand_pred, r.phase))
        if t >= 1.2:
            truth = traj.at(t + DT).q
            err.append(np.degrees(np.subtract(r.phi_pred, truth)))
            held.append(np.degrees(np.subtract((r.estimate.phi1, r.estimate.phi2), truth)))
            std.append(np.degrees(r.std_pred))
    err, held, std = np.array(err), np.array(held), np.array(std)
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    assert np.all(rms <= 0.5) and np.abs(err).max() <= 2.0, (rms, np.abs(err).max())
    assert np.sqrt(np.mean(held ** 2)) > 2 * rms.max()
    assert 0.3 < np.mean(std, axis=0).max() / rms.max() < 5.0


def task_poses(traj, t, sigma=0.002, rate_sigma=0.05, seed=0):
    rng = np.random.default_rng(seed)
    ref = traj.at(t)
    return np.add(ref.q, sigma * rng.standard_normal(2)), np.add(ref.dq, rate_sigma * rng.standard_normal(2))


@pytest.mark.parametrize("t_start, period", [(0.0, 6.0), (1.7, 6.0), (0.4, 6.6), (0.9, 5.4)])
def test_phase_from_the_pose_on_a_shifted_and_a_stretched_task(t_start, period):
    """The task started late and run 10 % slower or faster than the estimator's nominal 6 s,
    its poses at 30 Hz with the rig's noise (2 mrad, 0.05 rad/s): from the first lift on,
    through the holds, the phase error is within 30 ms RMS (the issue) over three cycles,
    and the estimated period within 1 % of the task's after the first cycle."""
    traj = TaskTrajectory(lower_pose(), period=period, t_start=t_start)
    est = PhaseEstimator(PhaseSettings(period=6.0))
    rng = np.random.default_rng(3)
    errors, periods = [], []
    for k in range(int((t_start + 3 * period) / DT)):
        t = k * DT
        if k % 33 == 0:
            q, dq = task_poses(traj, t, seed=int(rng.integers(1 << 30)))
            est.observe(t, q, dq)
        phase, status, T = est.phase(t)
        if t >= t_start + period / 6 + 0.45:                    # the first lift is under way (locked)
            assert status == PhaseStatus.LOCKED
            errors.append(((phase - traj.at(t).phase + 0.5) % 1.0 - 0.5) * period)
            if t > t_start + period:
                periods.append(T)
    rms = math.sqrt(np.mean(np.square(errors)))
    assert rms <= 0.030, rms
    assert np.max(np.abs(np.array(periods) / period - 1)) < 0.01


def test_phase_searches_until_the_arm_moves_and_is_lost_without_poses():
    est = PhaseEstimator()
    q_low = lower_pose()
    for k in range(30):                                          # at rest in the lower pose: 0 .. 1 s
        est.observe(k / 30, q_low, (0.0, 0.0))
    assert est.phase(1.0)[1] == PhaseStatus.SEARCHING and est.phase(1.0)[0] == 0.0
    traj = TaskTrajectory(q_low, period=6.0)
    for k in range(30, 60):                                      # the lift: 1.0 .. 2.0 s
        est.observe(k / 30, traj.at(k / 30).q, traj.at(k / 30).dq)
    phase, status, _ = est.phase(2.0)
    assert status == PhaseStatus.LOCKED and abs(phase - traj.at(2.0).phase) * 6.0 < 0.02
    phase, status, _ = est.phase(2.0 + 0.31)                     # no pose for longer than lost_after
    assert status == PhaseStatus.LOST and math.isfinite(phase)


def test_all_sensors_dead_drop_the_phase_and_the_prediction_holds(project_fmus):
    """Through fmpy: the rig locks on a lift; then every sensor fails (failed_sensors, a
    tunable parameter): the frames are invalid, the prediction stops extrapolating after its
    horizon (pred_valid 0), phase_valid drops within lost_after and every output stays finite."""
    traj = TaskTrajectory(lower_pose(), period=6.0)
    h = FmuHarness(project_fmus / "Lidar.fmu", ["phi1", "phi2"],
                   ["phi1_pred", "phi2_pred", "phi1_pred_std", "pred_valid", "phase", "phase_valid", "phase_status",
                    "period_est", "valid", "latency", "x_hand_pred"], {"width": 96, "height": 72})
    outs = []
    for k in range(1000, 2400):
        t = k * DT
        if k == 1800:
            h.set("failed_sensors", 255)
        outs.append((t + DT, h.step(DT, **dict(zip(("phi1", "phi2"), traj.at(t).q, strict=False)))))
    h.close()
    assert all(math.isfinite(float(v)) for _, o in outs for v in o.values())
    locked = [o for t, o in outs if 1.7 < t < 1.8]
    assert all(o["phase_valid"] == 1 and o["phase_status"] == 1 and o["pred_valid"] for o in locked)
    assert abs(locked[-1]["phi1_pred"] - traj.at(1.8).q[0]) < math.radians(1.0)
    late = [o for t, o in outs if t > 1.8 + 0.05 + 0.3 + 0.04]   # the last frame published, lost_after passed
    assert late and all(o["phase_valid"] == 0 and o["phase_status"] == 2 and not o["valid"] for o in late)
    assert all(not o["pred_valid"] for t, o in outs if t > 1.8 + 0.05 + 0.25 + 0.04)
    assert len({o["phi1_pred"] for o in late}) == 1              # held, not extrapolated


def test_controller_ramps_the_support_down_while_the_phase_is_not_valid(small_model):
    """SampledMPC (phase_source input): before the MPC has its state, a phase flagged not valid
    leaves the warm-up feedback commanding (it does not use the phase); once the MPC runs, the
    command ramps to zero at the rate limit, status PHASE_INVALID; valid again, the MPC goes on."""
    s = MpcSettings(warmup_gain=50.0)
    ctrl = SampledMPC(small_model, s)
    dt, P = small_model.dt, small_model.window.period
    k = 0
    for _ in range(5):                                          # not locked yet: the warm-up commands
        ctrl.step(k * dt, -1.0, -3.0, 0.0, phase_valid=False)
        k += 1
    assert ctrl.status == MpcStatus.WARMING_UP and ctrl.command > 0
    for _ in range(3 * P):                                     # warm-up and MPC on a phase that advances
        ctrl.step(k * dt, -1.0 + 0.5 * math.sin(2 * math.pi * k / P), -3.0, (k / P) % 1.0)
        k += 1
    u0 = ctrl.command
    assert ctrl.status == MpcStatus.OK and u0 > 0
    du = s.rate_limit * dt
    for j in range(5):
        u = ctrl.step(k * dt, -1.0, -3.0, (k / P) % 1.0, phase_valid=False)
        k += 1
        assert ctrl.status == MpcStatus.PHASE_INVALID and u == pytest.approx(max(0.0, u0 - (j + 1) * du))
    ctrl.step(k * dt, -1.0, -3.0, (k / P) % 1.0)
    assert ctrl.status != MpcStatus.PHASE_INVALID


@pytest.mark.slow   # 24 s of the six-FMU loop
def test_exo_falls_back_safely_when_every_sensor_dies(project_fmus, tmp_path):
    """`exo` as shipped with all 8 sensors failing at 20 s (an event on failed_sensors): the
    MPC ran on the LiDAR's phase before (status 0), the phase drops within 0.3 s of the last
    frame plus a frame, the support then ramps to zero at the rate limit (150 N in 75 ms)
    with status 5 and stays there; every recorded value is finite."""
    from conftest import ROOT, write_toml

    from cosim.runner import run_scenario
    path = write_toml(tmp_path / "exo_dead.toml", f'[scenario]\nbase = "{ROOT}/cosim/scenarios/exo.toml"\n'
                                                  'name = "exo_dead"\nstop = 24.0\n[[events]]\ntime = 20.0\n'
                                                  'set = { "Lidar.failed_sensors" = 255 }\n')
    summary, r = run_scenario(path, None)
    assert summary["complete"]
    t = r["time"]
    for name in r.dtype.names:
        assert np.all(np.isfinite(r[name])), name
    before = (t > 14.0) & (t < 20.0)
    assert np.all(r["Lidar.phase_valid"][before] == 1) and np.any(r["Controller.status"][before] == 0)
    gone = t >= 20.0 + 0.3 + 0.05
    assert np.all(r["Lidar.phase_valid"][gone] == 0)
    off = t >= 20.0 + 0.3 + 0.05 + 0.075 + 0.02
    assert np.all(r["Controller.F_cmd"][off] == 0.0) and np.all(r["Controller.status"][off] == 5)
    assert np.all(r["Cobot.F_sup"][t >= 21.0] < 1.0)
