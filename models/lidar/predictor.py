"""The arm's pose for now from the rig's frames: a Kalman filter over the published
estimates with a constant-acceleration motion model per angle.

A frame's estimate refers to its mean shot time t_ref and reaches a reader only
after the last sensor fired and the processing time passed: 15 ms to 50 ms later at
30 Hz. What a controller needs is the pose at the time it reads. Per angle the
filter's state is (phi, dphi, ddphi) at the time of the last update, driven by
white jerk of spectral density `jerk_psd` (the continuous Wiener-process
acceleration model: Bar-Shalom, Li, Kirubarajan 2001, Sect. 6.2.3). A valid frame
is a measurement of phi (and of dphi: the fit estimates each frame's rates from the
sensors' staggered shot times) at t_ref; `predict(t)` extrapolates the state to t
and gives its standard deviation from the covariance. The two angles are filtered
independently (the fit's errors of phi1 and phi2 are only weakly correlated).

Invalid frames are not measurements: the prediction runs on from the last valid
one, its uncertainty growing, up to `max_horizon`; beyond that the prediction is
held at the pose max_horizon after the last valid frame (extrapolating an
acceleration for longer runs away) and flagged stale. Frames arriving out of order
(t_ref not after the last update) are ignored.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .extraction import Estimate


@dataclass(frozen=True)
class PredictorSettings:
    jerk_psd: float = 100.0        # rad^2/s^5: white-jerk spectral density of the motion model
    sigma_phi: float = 0.002       # rad: the fit's angle noise per frame (measured by bench/bench_lidar.py)
    sigma_rate: float = 0.15       # rad/s: the fit's rate noise per frame
    max_horizon: float = 0.25      # s: longest extrapolation from the last valid frame


@dataclass
class Prediction:
    phi: tuple[float, float]
    dphi: tuple[float, float]
    std: tuple[float, float]       # rad, standard deviation of phi
    fresh: bool                    # a valid frame within max_horizon


def _transition(h: float) -> np.ndarray:
    return np.array([[1.0, h, 0.5 * h * h], [0.0, 1.0, h], [0.0, 0.0, 1.0]])


def _process_noise(h: float, q: float) -> np.ndarray:
    h2, h3, h4, h5 = h * h, h ** 3, h ** 4, h ** 5
    return q * np.array([[h5 / 20, h4 / 8, h3 / 6], [h4 / 8, h3 / 3, h2 / 2], [h3 / 6, h2 / 2, h]])


class PosePredictor:
    def __init__(self, settings: PredictorSettings = PredictorSettings()):
        self.s = settings
        self.x: np.ndarray | None = None        # 3 x 2: (phi, dphi, ddphi) per angle, at self.t
        self.P: list[np.ndarray] = []
        self.t = -math.inf
        self._H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        self._R = np.diag([settings.sigma_phi ** 2, settings.sigma_rate ** 2])

    def update(self, e: Estimate) -> bool:
        """Take a frame's estimate; False if it is no measurement (invalid, or not newer)."""
        if not e.valid or not e.t_ref > self.t or not all(map(math.isfinite, (e.phi1, e.phi2, e.dphi1, e.dphi2))):
            return False
        z = np.array([[e.phi1, e.phi2], [e.dphi1, e.dphi2]])
        if self.x is None:
            self.x = np.vstack([z, np.zeros((1, 2))])
            big = np.diag([self.s.sigma_phi ** 2, self.s.sigma_rate ** 2, 10.0 ** 2])
            self.P = [big.copy(), big.copy()]
            self.t = e.t_ref
            self._cache()
            return True
        h = e.t_ref - self.t
        F, Q = _transition(h), _process_noise(h, self.s.jerk_psd)
        H, R = self._H, self._R
        for j in range(2):
            x = F @ self.x[:, j]
            P = F @ self.P[j] @ F.T + Q
            S = H @ P @ H.T + R
            K = np.linalg.solve(S, H @ P).T
            self.x[:, j] = x + K @ (z[:, j] - H @ x)
            IKH = np.eye(3) - K @ H
            self.P[j] = IKH @ P @ IKH.T + K @ R @ K.T      # Joseph form: stays symmetric positive
        self.t = e.t_ref
        self._cache()
        return True

    def _cache(self) -> None:
        """The state as Python floats, for `predict`."""
        self._x_list = [tuple(float(v) for v in self.x[:, j]) for j in range(2)]
        self._P_list = [P.tolist() for P in self.P]

    def predict(self, t: float) -> Prediction | None:
        """The pose at time t (None before the first valid frame)."""
        if self.x is None:
            return None
        # runs every step: scalar arithmetic, the first rows of F x and F P F' + Q(age) only
        age = t - self.t
        h = min(max(age, 0.0), self.s.max_horizon)
        a = max(age, 0.0)
        f = (1.0, h, 0.5 * h * h)
        q = self.s.jerk_psd * a ** 5 / 20.0
        phi, dphi, std = [], [], []
        for (x0, x1, x2), P in zip(self._x_list, self._P_list, strict=True):
            phi.append(x0 + h * x1 + f[2] * x2)
            dphi.append(x1 + h * x2)
            var = sum(f[i] * P[i][k] * f[k] for i in range(3) for k in range(3)) + q
            std.append(math.sqrt(max(var, 0.0)))
        return Prediction((phi[0], phi[1]), (dphi[0], dphi[1]), (std[0], std[1]), age <= self.s.max_horizon)
