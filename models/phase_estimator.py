"""The task's phase from the observed pose: where along its reference path the
mock-up is, and how fast it goes (the controller's phase input without Task.phase).

The task's path (models/task.py) is a straight line in joint space between the
lower pose q_low and the overhead pose q_high, travelled by a minimum-jerk profile
f(s) in each move: q = q_low + f (q_high - q_low) while lifting (phase b0 + s
SEGMENTS[1]) and q = q_high - f (q_high - q_low) while lowering, with holds at both
ends. A pose q with rate dq measures

    f  = (q - q_low).D / |D|^2,   df = dq.D / |D|^2    (D = q_high - q_low)

so while the arm moves (f away from 0 and 1, df away from 0) it gives the phase
(s = f^-1(f) on the lift if df > 0, on the lowering if df < 0) and the phase rate
nu = SEG df / f'(s), SEG the move's fraction of the cycle: the period 1/nu is
measured, not assumed. Near the ends f'(s) vanishes and these measurements lose
their information: they are weighted by it (variance ~ 1/f'(s)^2) and left out
where f'(s) is small or the pose is off the path.

A phase oscillator filters them: a Kalman filter on (Phi, nu), Phi the unwrapped
phase in cycles, Phi' = nu, nu a slow random walk. Through the holds (the pose does
not change) it runs on at the estimated rate. A pose at rest at one end bounds the
phase to that end's hold and the flat ends of the moves next to it (the task has not
started the next move yet, or already finished the last one): a prediction outside
is moved to the nearest phase so allowed.

Status: SEARCHING until the first move is seen (no phase yet; output 0), LOCKED,
LOST when no valid pose came for `lost_after` (the phase runs on at the estimated
rate, finite, but is not vouched for); a lost filter locks again at the next move
measurement that fits. A measurement far from the prediction (more than `gate`
cycles) is rejected; `relock_after` rejections in a row restart the lock from the
measurements (a task restarted at another phase).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from .task import _BOUNDS, OVERHEAD_POSE, SEGMENTS, _min_jerk, lower_pose


class PhaseStatus(IntEnum):
    SEARCHING = 0
    LOCKED = 1
    LOST = 2


@dataclass(frozen=True)
class PhaseSettings:
    period: float = 6.0            # s, the nominal task period: the rate's prior
    sigma_f: float = 0.004         # path fraction: the pose's error along the path (the arm's tracking error)
    sigma_df: float = 0.03         # 1/s: the error of the path rate
    min_slope: float = 0.6         # least f'(s) at which a move measures the phase (its peak is 1.875)
    max_off_path: float = 0.1      # rad: farthest distance of the pose from the path line
    rate_walk: float = 1e-10       # (1/s)^2 per s: random walk of the phase rate
    phase_walk: float = 1e-9       # cycles^2 per s: random walk of the phase
    gate: float = 0.08             # cycles: largest accepted innovation
    relock_after: int = 8          # rejected measurements in a row that restart the lock
    lost_after: float = 0.3        # s without a valid pose after which the phase is LOST
    at_rest: float = 0.02          # path fraction from an end within which a pose at rest is in the hold


_S = np.linspace(0.0, 1.0, 2001)
_F = np.array([_min_jerk(s)[0] for s in _S])


def _inverse_min_jerk(f: float) -> float:
    return float(np.interp(min(max(f, 0.0), 1.0), _F, _S))


class PhaseEstimator:
    def __init__(self, settings: PhaseSettings = PhaseSettings(), q_low=None, q_high=OVERHEAD_POSE):
        self.s = settings
        self.q_low = np.asarray(q_low if q_low is not None else lower_pose(), float)
        self.D = np.asarray(q_high, float) - self.q_low
        self.D2 = float(self.D @ self.D)
        self.x = np.array([0.0, 1.0 / settings.period])      # (Phi, nu)
        self.P = np.diag([1.0, (0.2 / settings.period) ** 2])
        self.t = 0.0
        self.status = PhaseStatus.SEARCHING
        self.t_pose = -math.inf
        self.rejected = 0
        s_edge = _inverse_min_jerk(settings.at_rest)            # a move's flat end: f within at_rest of it
        b0, b1, b2 = _BOUNDS
        # allowed phase fractions of a pose at rest: low (wrapping through 0), high
        self._rest = {0: (b2 + SEGMENTS[3] * (1.0 - s_edge), 1.0 + b0 + SEGMENTS[1] * s_edge),
                      1: (b0 + SEGMENTS[1] * (1.0 - s_edge), b2 + SEGMENTS[3] * s_edge)}

    # -- the oscillator in time ---------------------------------------------------------
    def _advance(self, t: float) -> None:
        h = t - self.t
        if h <= 0:
            return
        F = np.array([[1.0, h], [0.0, 1.0]])
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + np.diag([self.s.phase_walk * h, self.s.rate_walk * h])
        self.t = t

    def _update(self, z: float, H: np.ndarray, r: float) -> None:
        S = float(H @ self.P @ H) + r
        K = self.P @ H / S
        self.x = self.x + K * (z - float(H @ self.x))
        self.P = (np.eye(2) - np.outer(K, H)) @ self.P

    # -- measurements ---------------------------------------------------------------------
    def measurement(self, q, dq) -> tuple[float, float, float, float] | None:
        """(phase fraction, its sigma, rate nu, its sigma) from a moving pose; None if the pose
        does not measure the phase (at rest, near a move's ends, off the path)."""
        q, dq = np.asarray(q, float), np.asarray(dq, float)
        d = q - self.q_low
        f = float(d @ self.D) / self.D2
        df = float(dq @ self.D) / self.D2
        if np.linalg.norm(d - f * self.D) > self.s.max_off_path or not 0.0 < f < 1.0 or df == 0.0:
            return None
        lift = df > 0
        s = _inverse_min_jerk(f if lift else 1.0 - f)
        slope = _min_jerk(s)[1]
        if slope < self.s.min_slope:
            return None
        seg = SEGMENTS[1] if lift else SEGMENTS[3]
        frac = (_BOUNDS[0] if lift else _BOUNDS[2]) + s * seg
        nu = seg * abs(df) / slope
        return frac, seg * self.s.sigma_f / slope, nu, seg * self.s.sigma_df / slope

    def observe(self, t: float, q, dq) -> None:
        """A valid pose q with rate dq (both angles, rad and rad/s) at time t."""
        self._advance(t)
        self.t_pose = t
        m = self.measurement(q, dq)
        if m is None:
            self._at_rest(q)
            return
        frac, sf, nu, snu = m
        if self.status == PhaseStatus.SEARCHING or self.rejected >= self.s.relock_after:
            self.x = np.array([math.floor(self.x[0]) + frac, nu])
            self.P = np.diag([sf ** 2, snu ** 2])
            self.status, self.rejected = PhaseStatus.LOCKED, 0
            return
        innovation = (frac - self.x[0] + 0.5) % 1.0 - 0.5
        if abs(innovation) > self.s.gate:
            self.rejected += 1
            return
        self.rejected = 0
        self._update(self.x[0] + innovation, np.array([1.0, 0.0]), sf ** 2)
        self._update(nu, np.array([0.0, 1.0]), snu ** 2)
        self.status = PhaseStatus.LOCKED

    def _at_rest(self, q) -> None:
        """A pose at rest in a hold bounds the phase (see the module's docstring)."""
        if self.status == PhaseStatus.SEARCHING:
            return
        f = float((np.asarray(q, float) - self.q_low) @ self.D) / self.D2
        end = 0 if f < self.s.at_rest else 1 if f > 1.0 - self.s.at_rest else None
        if end is None:
            return
        lo, hi = self._rest[end]
        frac = self.x[0] % 1.0
        if lo <= frac <= hi or lo <= frac + 1.0 <= hi:
            return
        # outside: to the nearer bound (distances around the cycle)
        to_lo, to_hi = (lo - frac) % 1.0, (frac - hi) % 1.0
        self.x[0] += to_lo if to_lo < to_hi else -to_hi

    # -- output ---------------------------------------------------------------------------
    def phase(self, t: float) -> tuple[float, PhaseStatus, float]:
        """(phase fraction in [0, 1), status, estimated period in s) at time t >= the last observation."""
        if self.status == PhaseStatus.LOCKED and t - self.t_pose > self.s.lost_after:
            self.status = PhaseStatus.LOST
        if self.status == PhaseStatus.SEARCHING:
            return 0.0, self.status, self.s.period
        h = max(t - self.t, 0.0)
        frac = (self.x[0] + self.x[1] * h) % 1.0
        nu = self.x[1]
        return (frac if frac < 1.0 else 0.0), self.status, 1.0 / max(nu, 1e-3)
