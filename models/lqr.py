"""LQR stabilisation of the arm about a static pose (paper, Sect. 8, Fig. 7).

The arm is linearised (minimal coordinates, models.arm_reference) about the pose
held by constant torques M1_op, M2_op, discretised with a zero-order hold at the
controller's sample period, and a discrete LQR on the deviations of (M1, M2)
from the operating torques is designed with python-control. Weights follow
Bryson's rule: Q = diag(1/dphi_max^2, 1/dphi_max^2, 1/w_max^2, 1/w_max^2),
R = diag(1/dM_max^2, 1/dM_max^2).
"""
from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from .arm_parameters import ArmParameters
from .arm_reference import linearize, static_pose
from .task import M1_LOW, M2_LOW

M1_OP, M2_OP = M1_LOW, M2_LOW   # N*m: the operating point is the task's lower hand position (paper, Sect. 8)


@dataclass
class LqrDesign:
    K: np.ndarray           # (2, 4): u - u_op = -K (x - x_op)
    x_op: np.ndarray        # (phi1, phi2, dphi1, dphi2)
    u_op: np.ndarray        # (M1, M2)
    Ad: np.ndarray
    Bd: np.ndarray
    dt: float

    @property
    def closed_loop_eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.Ad - self.Bd @ self.K)

    @property
    def open_loop_eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.Ad)


def design_lqr(p: ArmParameters = ArmParameters(), dt: float = 0.01, dphi_max: float = 0.01,
               rate_max: float = 0.2, dM_max: float = 2.0, M_op=(M1_OP, M2_OP)) -> LqrDesign:
    q_op = static_pose(M_op[0], M_op[1], p, guess=(-0.2, 0.4))
    A, B = linearize(q_op, (M_op[0], M_op[1], 0.0, 0.0), p)
    sysd = control.c2d(control.ss(A, B[:, :2], np.eye(4), np.zeros((4, 2))), dt, "zoh")
    Ad, Bd = np.asarray(sysd.A), np.asarray(sysd.B)
    Q = np.diag([dphi_max ** -2] * 2 + [rate_max ** -2] * 2)
    R = np.diag([dM_max ** -2] * 2)
    K, _, _ = control.dlqr(Ad, Bd, Q, R)
    return LqrDesign(np.asarray(K), np.r_[q_op, 0.0, 0.0], np.asarray(M_op, float), Ad, Bd, dt)


class LqrController:
    """Sampled state feedback; `enabled=False` holds the operating torques (the free arm)."""

    def __init__(self, design: LqrDesign, enabled: bool = True, M_limit: float = 20.0):
        self.d, self.enabled, self.M_limit = design, enabled, M_limit

    def step(self, phi1: float, phi2: float, dphi1: float, dphi2: float) -> tuple[float, float]:
        u = self.d.u_op
        if self.enabled:
            u = u - self.d.K @ (np.array([phi1, phi2, dphi1, dphi2]) - self.d.x_op)
        lim = self.M_limit
        return min(max(float(u[0]), -lim), lim), min(max(float(u[1]), -lim), lim)
