"""Arm pose from the merged point cloud of the rig (never from ground truth).

1. Merge: every sensor's points into the shoulder frame with its extrinsics,
   keeping sensor id and timestamp per point (an Open3D tensor point cloud).
2. Background: keep points in the arm's reach and near its plane, then drop
   those within `bg_distance` of the static background cloud (recorded without
   the arm; Open3D's nearest-neighbour distance).
3. Fit the planar two-segment chain hinged at the shoulder: each point's
   residual is its distance to the nearest part's axis minus that part's
   radius (the sensors see the capsules' surfaces). The parts: the two
   segments, the payload sphere and the cobot's link bar, which rides on the
   upper arm at a known place and would otherwise pull the fit towards it. Because every sensor fires
   at its own time inside the frame, the chain moves during a frame: the fit
   estimates angles and rates, phi_j(t) = phi_j + w_j (t - t_ref), by
   iteratively reweighted Gauss-Newton with Huber weights (the cobot's link,
   stray background points and the payload are outliers).
4. Quality: the points used and the RMS residual; invalid frames (too few
   points, poor fit, empty) keep the last estimate.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import open3d as o3d

from .. import kinematics as kin
from .rig import ArmGeometry, transform_points


@dataclass
class SensorShot:
    sensor: int
    time: float              # s, when the sensor fired
    points: np.ndarray       # (n, 3), in the sensor's own frame


@dataclass
class Estimate:
    phi1: float
    phi2: float
    dphi1: float
    dphi2: float
    t_ref: float             # s, the time the angles refer to
    n_points: int
    residual: float          # m, RMS of the inlier residuals
    valid: bool

    def points(self, geo: ArmGeometry) -> kin.ArmPoints:
        return kin.forward(self.phi1, self.phi2, geo.l1, geo.l2)


def merge(shots: list[SensorShot], calibration: dict[int, np.ndarray]) -> o3d.t.geometry.PointCloud:
    """One cloud in the shoulder frame with per-point attributes `sensor` and `time`."""
    pos, sid, tim = [], [], []
    for s in shots:
        if len(s.points) == 0:
            continue
        pos.append(transform_points(calibration[s.sensor], s.points))
        sid.append(np.full(len(s.points), s.sensor, np.int32))
        tim.append(np.full(len(s.points), s.time))
    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor(np.vstack(pos) if pos else np.zeros((0, 3)))
    pcd.point.sensor = o3d.core.Tensor(np.concatenate(sid)[:, None] if sid else np.zeros((0, 1), np.int32))
    pcd.point.time = o3d.core.Tensor(np.concatenate(tim)[:, None] if tim else np.zeros((0, 1)))
    return pcd


class ArmExtractor:
    def __init__(self, calibration: dict[int, np.ndarray], background: np.ndarray,
                 geometry: ArmGeometry = ArmGeometry(), bg_distance: float = 0.02, min_points: int = 150,
                 max_residual: float = 0.015, huber: float = 0.01):
        self.calibration = calibration
        self.geo = geometry
        bg = np.asarray(background, float).reshape(-1, 3)
        self._nns = None
        if len(bg):   # nearest-neighbour index of the background, built once
            self._nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(bg))
            self._nns.knn_index()
        self.bg_distance, self.min_points, self.max_residual, self.huber = bg_distance, min_points, max_residual, huber
        self.last: Estimate | None = None

    # -- segmentation --------------------------------------------------------------
    def arm_points(self, cloud: o3d.t.geometry.PointCloud):
        """Positions and times of the points that belong to the arm."""
        P = cloud.point.positions.numpy()
        T = cloud.point.time.numpy().ravel()
        g = self.geo
        band = max(g.r1, g.r2, g.r_payload) + 0.04
        reach = g.l1 + g.l2 + max(g.r2, g.r_payload) + 0.05
        keep = (np.abs(P[:, 1]) < band) & (np.einsum("ij,ij->i", P, P) < reach ** 2)
        P, T = P[keep], T[keep]
        if len(P) and self._nns is not None:
            _, d2 = self._nns.knn_search(o3d.core.Tensor(P), 1)
            far = d2.numpy().ravel() > self.bg_distance ** 2
            P, T = P[far], T[far]
        return P, T

    # -- the chain model -------------------------------------------------------------
    def _residuals(self, theta, P, dt, jac=True):
        g = self.geo
        p1 = theta[0] + theta[2] * dt
        p2 = theta[1] + theta[3] * dt
        s1, c1, s2, c2 = np.sin(p1), np.cos(p1), np.sin(p2), np.cos(p2)
        x, z = P[:, 0], P[:, 2]
        y2 = P[:, 1] ** 2
        # upper arm: axis from 0 to l1 (s1, -c1)
        t1 = np.clip((x * s1 - z * c1) / g.l1, 0.0, 1.0)
        qx1, qz1 = g.l1 * t1 * s1, -g.l1 * t1 * c1
        d1 = np.sqrt((x - qx1) ** 2 + (z - qz1) ** 2 + y2)
        # forearm: from the elbow along (s2, -c2)
        ex, ez = g.l1 * s1, -g.l1 * c1
        t2 = np.clip(((x - ex) * s2 - (z - ez) * c2) / g.l2, 0.0, 1.0)
        qx2, qz2 = ex + g.l2 * t2 * s2, ez - g.l2 * t2 * c2
        d2 = np.sqrt((x - qx2) ** 2 + (z - qz2) ** 2 + y2)
        r_a, r_b = d1 - g.r1, d2 - g.r2
        use_b = np.abs(r_b) < np.abs(r_a)
        res = np.where(use_b, r_b, r_a)
        if g.r_payload > 0:
            hx, hz = ex + g.l2 * s2, ez - g.l2 * c2
            d3 = np.sqrt((x - hx) ** 2 + (z - hz) ** 2 + y2)
            r_c = d3 - g.r_payload
            use_c = np.abs(r_c) < np.abs(res)
            res = np.where(use_c, r_c, res)
        else:
            use_c = np.zeros(len(P), bool)
        if g.r_link > 0:   # the link bar: parallel to y from the pad (c = a e1 - off n1)
            cx, cz = g.a_contact * s1 - g.pad_offset * c1, -g.a_contact * c1 - g.pad_offset * s1
            yl = P[:, 1] - np.clip(P[:, 1], 0.0, g.link_length)
            d4 = np.sqrt((x - cx) ** 2 + (z - cz) ** 2 + yl ** 2)
            r_d = d4 - g.r_link
            use_d = np.abs(r_d) < np.abs(res)
            res = np.where(use_d, r_d, res)
            use_c &= ~use_d
            use_b &= ~use_d
        else:
            use_d = np.zeros(len(P), bool)
        if not jac:
            return res
        # d residual / d theta = -u . dq/dtheta, u the unit vector from the axis point to the point
        ux1, uz1 = (x - qx1) / np.maximum(d1, 1e-9), (z - qz1) / np.maximum(d1, 1e-9)
        ux2, uz2 = (x - qx2) / np.maximum(d2, 1e-9), (z - qz2) / np.maximum(d2, 1e-9)
        J = np.zeros((len(P), 4))
        # upper arm: q = l1 t1 e(p1) -> dq/dp1 = l1 t1 n(p1), n = (c1, s1)
        ja = -(ux1 * c1 + uz1 * s1) * g.l1 * t1
        # forearm: dq/dp1 = l1 n(p1) (the elbow moves), dq/dp2 = l2 t2 n(p2)
        jb1 = -(ux2 * c1 + uz2 * s1) * g.l1
        jb2 = -(ux2 * c2 + uz2 * s2) * g.l2 * t2
        J[:, 0] = np.where(use_b, jb1, ja)
        J[:, 1] = np.where(use_b, jb2, 0.0)
        if g.r_payload > 0:
            ux3, uz3 = (x - hx) / np.maximum(d3, 1e-9), (z - hz) / np.maximum(d3, 1e-9)
            J[use_c, 0] = -(ux3 * c1 + uz3 * s1)[use_c] * g.l1
            J[use_c, 1] = -(ux3 * c2 + uz3 * s2)[use_c] * g.l2
        if g.r_link > 0:   # dc/dphi1 = a n1 + off e1
            ux4, uz4 = (x - cx) / np.maximum(d4, 1e-9), (z - cz) / np.maximum(d4, 1e-9)
            dcx, dcz = g.a_contact * c1 + g.pad_offset * s1, g.a_contact * s1 - g.pad_offset * c1
            J[use_d, 0] = -(ux4 * dcx + uz4 * dcz)[use_d]
            J[use_d, 1] = 0.0
        J[:, 2], J[:, 3] = J[:, 0] * dt, J[:, 1] * dt
        return res, J

    def _initial_guess(self, P) -> np.ndarray:
        """Grid search: the upper arm over the points near the shoulder, then the forearm."""
        g = self.geo
        rr = np.sqrt(P[:, 0] ** 2 + P[:, 2] ** 2)
        grid = np.radians(np.arange(-180.0, 180.0, 6.0))
        near = P[rr < 0.8 * g.l1]
        best = (np.inf, 0.0, 0.0)
        cost = lambda r: np.sum(np.minimum(r ** 2, 0.03 ** 2))
        for p1 in grid:
            c1 = cost(self._residuals(np.array([p1, p1, 0, 0]), near, 0.0, jac=False)) if len(near) else 0.0
            if c1 < best[0]:
                best = (c1, p1, p1)
        p1 = best[1]
        far = P[rr > 0.6 * g.l1]
        best2 = (np.inf, p1)
        for p2 in grid:
            c2 = cost(self._residuals(np.array([p1, p2, 0, 0]), far, 0.0, jac=False))
            if c2 < best2[0]:
                best2 = (c2, p2)
        return np.array([p1, best2[1], 0.0, 0.0])

    def fit(self, P, times, t_ref, guess=None, iterations: int = 12) -> tuple[np.ndarray, float, int]:
        """Angles and rates at t_ref; returns (theta, RMS inlier residual, inliers)."""
        dt = times - t_ref
        spread = np.ptp(times) if len(times) else 0.0
        theta = self._initial_guess(P) if guess is None else np.array(guess, float)
        free = 4 if spread > 1e-3 else 2       # rates are observable only if the shots span time
        for _ in range(iterations):
            r, J = self._residuals(theta, P, dt)
            w = np.where(np.abs(r) <= self.huber, 1.0, self.huber / np.maximum(np.abs(r), 1e-12))
            Jw = J[:, :free] * w[:, None]
            H = Jw.T @ J[:, :free] + 1e-9 * np.eye(free)
            step = np.linalg.solve(H, -Jw.T @ r)
            theta[:free] += step
            if np.max(np.abs(step[:2])) < 1e-7:
                break
        r = self._residuals(theta, P, dt, jac=False)
        inl = np.abs(r) < 3 * self.huber
        rms = float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else math.inf
        return theta, rms, int(inl.sum())

    # -- one frame -------------------------------------------------------------------
    def process(self, shots: list[SensorShot], t_ref: float | None = None) -> Estimate:
        cloud = merge(shots, self.calibration)
        P, T = self.arm_points(cloud)
        if t_ref is None:
            t_ref = float(np.mean([s.time for s in shots])) if shots else 0.0
        if len(P) < self.min_points:
            return self._hold(t_ref)
        guess = None
        if self.last is not None and self.last.valid and abs(t_ref - self.last.t_ref) < 0.2:
            h = t_ref - self.last.t_ref
            guess = [self.last.phi1 + self.last.dphi1 * h, self.last.phi2 + self.last.dphi2 * h,
                     self.last.dphi1, self.last.dphi2]
        def good(theta, rms, n):
            return n >= self.min_points and rms <= self.max_residual and bool(np.all(np.isfinite(theta)))

        theta, rms, n = self.fit(P, T, t_ref, guess)
        if not good(theta, rms, n):
            if guess is not None:            # a tracking failure: retry from scratch
                theta, rms, n = self.fit(P, T, t_ref, None)
            if not good(theta, rms, n):
                return self._hold(t_ref, n, rms)
        p1 = float(theta[0])
        p2 = kin.unwrap(float(theta[1]), p1)             # elbow flexion phi2 - phi1 in (-pi, pi]
        if self.last is not None:                          # continuous angles from frame to frame
            shift = kin.unwrap(p1, self.last.phi1) - p1
            p1, p2 = p1 + shift, p2 + shift
        self.last = Estimate(p1, p2, float(theta[2]), float(theta[3]), t_ref, n, rms, True)
        return self.last

    def _hold(self, t_ref, n=0, rms=math.inf) -> Estimate:
        """Invalid frame: the last estimate, flagged invalid (never NaN)."""
        held = self.last or Estimate(0.0, 0.0, 0.0, 0.0, t_ref, 0, 0.0, False)
        return replace(held, n_points=n, residual=rms if math.isfinite(rms) else 0.0, valid=False)
