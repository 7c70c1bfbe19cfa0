"""What the rig tells a controller at every step: the published frame estimate, the
pose predicted to the step's end with its uncertainty (models/lidar/predictor.py),
and the task phase from that pose (models/phase_estimator.py).

`step(t, dt, phi1, phi2)`: the rig advances to t (its sensors see the pose of t),
publishes what is ready by t + dt, and everything returned refers to t + dt, the
time the outputs are read at. The predictor takes each published valid frame at
its reference time; the phase estimator takes the predictor's filtered pose and
rate at that same time, so both use each frame once, as published (never before).
"""
from __future__ import annotations

import math
from typing import NamedTuple

from .. import kinematics as kin
from ..phase_estimator import PhaseEstimator, PhaseStatus
from .extraction import Estimate
from .pipeline import LidarPipeline
from .predictor import PosePredictor
from .rig import ArmGeometry


class RigReading(NamedTuple):
    estimate: Estimate | None       # the last published frame's estimate (None before the first)
    latency: float                  # s, its age at publication
    phi_pred: tuple[float, float]   # rad, the pose predicted to t + dt
    dphi_pred: tuple[float, float]  # rad/s
    std_pred: tuple[float, float]   # rad, 1 sigma
    hand_pred: tuple[float, float]  # m, (x, z) of the predicted pose
    pred_valid: bool                # a valid frame within the predictor's horizon
    phase: float                    # fraction of the task cycle in [0, 1)
    phase_status: PhaseStatus
    period: float                   # s, the estimated task period
    published: bool                 # `estimate` was published in this step


class RigObserver:
    def __init__(self, pipeline: LidarPipeline, predictor: PosePredictor, phase: PhaseEstimator,
                 geometry: ArmGeometry = ArmGeometry()):
        self.pipeline, self.predictor, self.phase_estimator, self.geo = pipeline, predictor, phase, geometry

    def step(self, t: float, dt: float, phi1: float = math.nan, phi2: float = math.nan) -> RigReading:
        out = self.pipeline.step(t, phi1, phi2, dt)
        if out is not None and self.predictor.update(out.estimate):
            p = self.predictor.x
            self.phase_estimator.observe(self.predictor.t, (p[0, 0], p[0, 1]), (p[1, 0], p[1, 1]))
        now = t + dt
        pred = self.predictor.predict(now)
        phase, status, period = self.phase_estimator.phase(now)
        last = self.pipeline.output
        est, latency = (last.estimate, last.latency) if last else (None, 0.0)
        if pred is None:                 # no valid frame yet: the last estimate (zeros before any), at rest
            q = (est.phi1, est.phi2) if est else (0.0, 0.0)
            phi, dphi, std, fresh = q, (0.0, 0.0), (math.pi, math.pi), False
        else:
            phi, dphi, std, fresh = pred.phi, pred.dphi, pred.std, pred.fresh
        pts = kin.forward(*phi, self.geo.l1, self.geo.l2)
        return RigReading(est, latency, phi, dphi, std, (pts.x_hand, pts.z_hand), fresh, phase, status, period,
                          out is not None)
