"""Virtual multi-sensor time-of-flight rig watching the mock-up (paper, Sect. 7).

Each sensor is modelled on the Intel RealSense L515: a pinhole depth camera with
the L515's depth field of view (70 x 55 deg), 30 Hz, range 0.25 .. 9 m,
Gaussian range noise (sigma 5 mm by default) and no return at grazing
incidence (certainly beyond 80 deg, with a probability rising from 60 deg).
Sensors are triggered one after another inside each 1/30 s frame so that they
do not interfere; each one sees the arm at its own trigger time.

World frame = the shoulder frame of the arm: x forward, z up, y along the
shoulder axis (the arm moves in the plane y = 0). A sensor's own frame is the
usual camera frame: z along the optical axis, x right, y down.

The scene (Open3D RaycastingScene; the static part cast once per sensor, each moving part
built once in its body frame and cast with the rays moved into that frame):
floor, the base stand behind the arm plane, the two arm segments as capsules,
an optional payload sphere at the hand, the cobot's link pushing on the upper
arm, and (for calibration only) an asymmetric target of three boxes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from .. import kinematics as kin

L515_FOV_DEG = (70.0, 55.0)
L515_RANGE_M = (0.25, 9.0)
FRAME_RATE_HZ = 30.0


@dataclass(frozen=True)
class SensorSpec:
    name: str
    T_world_sensor: np.ndarray      # 4x4, sensor frame -> world (shoulder) frame
    width: int = 160
    height: int = 120
    fov_deg: tuple = L515_FOV_DEG
    range_m: tuple = L515_RANGE_M
    trigger_offset: float = 0.0     # s after the frame start

    @property
    def K(self) -> np.ndarray:
        fx = 0.5 * self.width / math.tan(math.radians(self.fov_deg[0]) / 2)
        fy = 0.5 * self.height / math.tan(math.radians(self.fov_deg[1]) / 2)
        return np.array([[fx, 0, (self.width - 1) / 2], [0, fy, (self.height - 1) / 2], [0, 0, 1.0]])

    @property
    def T_sensor_world(self) -> np.ndarray:
        return np.linalg.inv(self.T_world_sensor)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (n x 3) mapped by the 4x4 homogeneous transform T."""
    return points @ T[:3, :3].T + T[:3, 3]


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_sensor of a camera at `eye` looking at `target` (z forward, y down)."""
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


TARGET = (0.1, 0.0, -0.05)   # the middle of the arm's workspace


def layout(n_sensors: int = 8, width: int = 160, height: int = 120) -> list[SensorSpec]:
    """The rig: 8 sensors around the mock-up on a 1.6 m circle at two heights (the
    paper's planned rig), or 4 (its current state); triggers spread over the frame."""
    if n_sensors == 8:
        azimuths = np.radians([20, 65, 115, 160, 200, 245, 295, 340])
        heights = [0.9, -0.3, 0.9, -0.3, 0.9, -0.3, 0.9, -0.3]
    elif n_sensors == 4:
        azimuths = np.radians([45, 135, 225, 315])
        heights = [0.6, 0.0, 0.6, 0.0]
    else:
        raise ValueError(f"sensor layout {n_sensors}: expected 8 or 4")
    period = 1.0 / FRAME_RATE_HZ
    out = []
    for i, (a, h) in enumerate(zip(azimuths, heights, strict=False)):
        eye = (TARGET[0] + 1.6 * math.cos(a), TARGET[1] + 1.6 * math.sin(a), h)
        out.append(SensorSpec(f"L515_{i}", look_at(eye, TARGET), width, height,
                              trigger_offset=i * period / n_sensors))
    return out


@dataclass(frozen=True)
class ArmGeometry:
    l1: float = 0.3
    l2: float = 0.3
    r1: float = 0.045       # m, upper-arm radius (aluminium segment with cover)
    r2: float = 0.035       # m, forearm radius
    r_payload: float = 0.0  # m, payload sphere at the hand (0: none)
    a_contact: float = 0.2  # m, shoulder to the cobot link's pad on the upper arm
    r_link: float = 0.02    # m, radius of the cobot's link bar (0: no link)
    link_length: float = 0.45  # m, the bar leaves the pad along +y (out of the arm plane)

    @property
    def pad_offset(self) -> float:
        """Distance of the link's axis from the upper arm's axis (it rests on the surface)."""
        return self.r1 + 0.015


@dataclass
class SceneOptions:
    calibration_target: bool = False   # the three-box target of the extrinsic calibration


def _capsule(a, b, r, resolution=16) -> o3d.geometry.TriangleMesh:
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    cyl = o3d.geometry.TriangleMesh.create_cylinder(radius=r, height=length, resolution=resolution, split=2)
    z = np.array([0.0, 0.0, 1.0])
    d = axis / length
    v = np.cross(z, d)
    s, c = np.linalg.norm(v), float(z @ d)
    if s < 1e-12:
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        R = np.eye(3) + vx + vx @ vx * ((1 - c) / s ** 2)
    cyl.rotate(R, center=(0, 0, 0))
    cyl.translate((a + b) / 2)
    mesh = cyl
    for end in (a, b):
        sph = o3d.geometry.TriangleMesh.create_sphere(radius=r, resolution=resolution // 2)
        sph.translate(end)
        mesh += sph
    return mesh


def _box(size, center) -> o3d.geometry.TriangleMesh:
    b = o3d.geometry.TriangleMesh.create_box(*size)
    b.translate(np.asarray(center, float) - np.asarray(size, float) / 2)
    return b


def static_meshes(opts: SceneOptions) -> list[o3d.geometry.TriangleMesh]:
    meshes = [_box((3.0, 3.0, 0.02), (0.0, 0.0, -1.21)),          # floor
              _box((0.12, 0.12, 1.4), (0.0, -0.2, -0.5)),         # base stand, behind the arm plane
              _box((0.15, 0.12, 0.15), (0.0, -0.1, 0.0))]         # servo housing on the shoulder axis
    if opts.calibration_target:
        meshes += [_box((0.30, 0.20, 0.40), (0.25, 0.05, -0.35)), _box((0.20, 0.30, 0.15), (-0.05, 0.1, 0.1)),
                   _box((0.10, 0.10, 0.25), (0.1, -0.05, 0.35))]
    return meshes


def _rot_y(phi: float) -> np.ndarray:
    """Rotation in the arm plane taking the downward vertical to e(phi) = (sin phi, 0, -cos phi)."""
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


class _Part:
    """One rigid moving part: its mesh in its own body frame, in a scene built once, and the
    capsule (segment a-b, radius r, body frame) that contains it: a cylinder's and a sphere's
    vertices lie on their surface, their facets inside."""

    def __init__(self, mesh: o3d.geometry.TriangleMesh, a, b, r: float):
        self.mesh = mesh
        self.a, self.b = np.asarray(a, float), np.asarray(b, float)
        self.radius = r * (1 + 1e-6) + 1e-6
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))

    @classmethod
    def capsule(cls, a, b, r: float, resolution: int = 16) -> _Part:
        return cls(_capsule(a, b, r, resolution), a, b, r)


class ArmMeshes:
    """The moving parts, each built once in its body frame; `poses(phi1, phi2)` places them.
    Upper arm: rotated by phi1 about the shoulder; forearm: rotated by phi2 about the elbow;
    the payload sphere: translated to the hand; the cobot's link bar: translated with its
    pad (it leaves the pad along +y). The last two never rotate."""

    def __init__(self, geo: ArmGeometry):
        self.geo = geo
        o = (0.0, 0.0, 0.0)
        self.parts = [_Part.capsule(o, (0, 0, -geo.l1), geo.r1), _Part.capsule(o, (0, 0, -geo.l2), geo.r2)]
        self.payload = geo.r_payload > 0
        if self.payload:
            sphere = o3d.geometry.TriangleMesh.create_sphere(radius=geo.r_payload, resolution=12)
            self.parts.append(_Part(sphere, o, o, geo.r_payload))
        self.link = geo.r_link > 0
        if self.link:
            self.parts.append(_Part.capsule(o, (0, geo.link_length, 0), geo.r_link, 12))

    def poses(self, phi1: float, phi2: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """(R, p) of each part, body frame -> world: x_world = R x_body + p."""
        g = self.geo
        pts = kin.forward(phi1, phi2, g.l1, g.l2)
        out = [(_rot_y(phi1), np.zeros(3)), (_rot_y(phi2), np.array([pts.x_elbow, 0.0, pts.z_elbow]))]
        if self.payload:
            out.append((np.eye(3), np.array([pts.x_hand, 0.0, pts.z_hand])))
        if self.link:
            out.append((np.eye(3), link_pad(phi1, g)))
        return out


def link_pad(phi1: float, g: ArmGeometry) -> np.ndarray:
    """Centre of the cobot link's pad at a_contact: it pushes the arm along +n1, so it rests
    on the -n1 side of the upper arm."""
    (e1x, e1z), (n1x, n1z) = kin.direction(phi1), kin.normal(phi1)
    return np.array([g.a_contact * e1x - g.pad_offset * n1x, 0.0, g.a_contact * e1z - g.pad_offset * n1z])


def _drop_chance(u: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Chance of no return for rays u (unit, n x 3) meeting surfaces of these normals: none
    beyond 80 deg incidence, a chance rising linearly from 60 deg."""
    cos_inc = np.abs(np.einsum("ij,ij->i", u, normals))
    return np.clip((np.degrees(np.arccos(np.minimum(cos_inc, 1.0))) - 60.0) / 20.0, 0.0, 1.0)


class _View:
    """A sensor's fixed projection: world -> sensor frame (R, t), intrinsics, image size."""

    def __init__(self, s: SensorSpec):
        T = s.T_sensor_world
        self.R, self.t, self.origin = T[:3, :3], T[:3, 3], s.T_world_sensor[:3, 3]
        K = s.K
        self.fx, self.fy, self.cx, self.cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        self.width, self.height = s.width, s.height

    def box(self, c: np.ndarray, r: float) -> tuple[int, int, int, int] | None:
        """Pixel box (u0, u1, v0, v1) that holds the image of the sphere (c, r), world; None
        if the sphere reaches behind the sensor."""
        x, y, z = self.R @ c + self.t
        if z - r <= 1e-6:
            return None
        zs = (z - r, z + r)
        us = [self.fx * xx / zz + self.cx for xx in (x - r, x + r) for zz in zs]
        vs = [self.fy * yy / zz + self.cy for yy in (y - r, y + r) for zz in zs]
        return math.floor(min(us)) - 1, math.ceil(max(us)) + 1, math.floor(min(vs)) - 1, math.ceil(max(vs)) + 1


def _rays_near(view: _View, u: np.ndarray, a: np.ndarray, b: np.ndarray, r: float) -> np.ndarray:
    """Indices of a sensor's rays (unit directions u, world) that pass within r of the segment
    a-b (world). Candidates: the pixels of the box that holds the images of the two end
    spheres (the capsule is their convex hull, so its image is the hull of theirs); then the
    exact distance between each ray's line and the segment."""
    boxes = [view.box(a, r), view.box(b, r)]
    if boxes[0] is None or boxes[1] is None:
        cand = np.arange(len(u))
    else:
        u0, v0 = max(0, min(bx[0] for bx in boxes)), max(0, min(bx[2] for bx in boxes))
        u1, v1 = min(view.width - 1, max(bx[1] for bx in boxes)), min(view.height - 1, max(bx[3] for bx in boxes))
        if u0 > u1 or v0 > v1:
            return np.zeros(0, np.int64)
        cand = (np.arange(v0, v1 + 1)[:, None] * view.width + np.arange(u0, u1 + 1)).ravel()
    # |P (d0 + tau w)|^2, P the projection across the ray, least over tau in [0, 1]
    d0, w = a - view.origin, b - a
    dw, ww0, dd = float(d0 @ w), float(w @ w), float(d0 @ d0)
    uc = u[cand]
    du, wu = uc @ d0, uc @ w
    tau = np.clip((du * wu - dw) / np.maximum(ww0 - wu * wu, 1e-12), 0.0, 1.0)
    dist2 = dd + tau * (2 * dw + tau * ww0) - (du + tau * wu) ** 2
    return cand[dist2 <= r * r]


class Rig:
    """Renders the sensors' depth returns, as point sets in each sensor's own frame."""

    def __init__(self, sensors: list[SensorSpec], geometry: ArmGeometry = ArmGeometry(),
                 options: SceneOptions | None = None, noise_sigma: float = 0.005, seed: int = 0,
                 dead_sensors: tuple = ()):
        self.sensors = sensors
        self.geo = geometry
        self.opts = options or SceneOptions()
        self.sigma = noise_sigma
        self.rng = np.random.default_rng(seed)
        self.dead = set(dead_sensors)
        static = o3d.t.geometry.RaycastingScene()
        for m in static_meshes(self.opts):
            static.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
        self._arm = ArmMeshes(self.geo)
        # per sensor, fixed: the unit ray directions in the world (incidence, the moving parts'
        # casts) and in the sensor frame (the returned points), and the static scene's hits
        # (range along the ray, m; the chance of no return at that incidence): it never moves.
        self._unit, self._static = [], []
        self._views = [_View(s) for s in sensors]
        for s in sensors:
            rays = self._make_rays(s)
            d = rays.numpy().reshape(-1, 6)[:, 3:]
            n = np.linalg.norm(d, axis=1)
            u = d / n[:, None]
            self._unit.append((u, u @ s.T_sensor_world[:3, :3].T))
            hit = static.cast_rays(rays)
            t = hit["t_hit"].numpy().ravel() * n
            self._static.append((t, _drop_chance(u, hit["primitive_normals"].numpy().reshape(-1, 3))))

    @staticmethod
    def _make_rays(s: SensorSpec) -> o3d.core.Tensor:
        return o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(s.K), o3d.core.Tensor(s.T_sensor_world), s.width, s.height)

    def _hits(self, i: int, phi1: float | None, phi2: float | None) -> tuple[np.ndarray, np.ndarray]:
        """Range (m, inf: no hit) of the first surface along each of sensor i's rays, and the
        chance of no return there. The static hits are cached; each moving part is cast in its
        own body frame (the rays moved by the inverse of its pose: ranges and hits are those of
        the part moved into the world), only for the rays that pass its capsule."""
        t_static, drop_static = self._static[i]
        if phi1 is None:
            return t_static, drop_static
        t, drop = t_static.copy(), drop_static.copy()
        view, u = self._views[i], self._unit[i][0]
        o = view.origin
        for part, (R, p) in zip(self._arm.parts, self._arm.poses(phi1, phi2), strict=True):
            near = _rays_near(view, u, R @ part.a + p, R @ part.b + p, part.radius)
            if not len(near):
                continue
            rays = np.empty((len(near), 6), np.float32)
            rays[:, :3] = R.T @ (o - p)
            rays[:, 3:] = u[near] @ R        # (R^T u)^T for each ray
            hit = part.scene.cast_rays(o3d.core.Tensor(rays))
            th = hit["t_hit"].numpy()
            closer = th < t[near]
            k = near[closer]
            t[k] = th[closer]
            drop[k] = _drop_chance(u[k], hit["primitive_normals"].numpy()[closer] @ R.T)
        return t, drop

    def shoot(self, i: int, phi1: float | None, phi2: float | None) -> np.ndarray:
        """Points (n x 3, sensor frame) that sensor i returns with the arm at (phi1, phi2);
        None angles: the arm is not there (background / calibration shots)."""
        if i in self.dead:
            return np.zeros((0, 3))
        t, drop = self._hits(i, phi1, phi2)
        unit_sensor = self._unit[i][1]
        s = self.sensors[i]
        idx = np.flatnonzero(np.isfinite(t))
        rng_m = t[idx]
        keep = (rng_m >= s.range_m[0]) & (rng_m <= s.range_m[1]) & (self.rng.random(len(idx)) >= drop[idx])
        noisy = rng_m[keep] + self.sigma * self.rng.standard_normal(int(keep.sum()))
        return unit_sensor[idx[keep]] * noisy[:, None]   # every ray starts at the sensor's origin
