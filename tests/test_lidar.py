"""LiDAR rig: static poses, ICP calibration, record/replay, failed sensor, occlusion, empty frames."""
import math

import numpy as np
import open3d as o3d
import pytest
from harness import FmuHarness

from models.lidar import calibration as cal
from models.lidar.extraction import ArmExtractor, SensorShot
from models.lidar.pipeline import LidarPipeline, ReplayedRig, SimulatedRig, world_points
from models.lidar.replay import ReplayReader, ReplayWriter
from models.lidar.rig import ArmGeometry, Rig, SceneOptions, layout, static_meshes

POSES = [(-0.2355, 0.3934), (1.0, 1.5), (2.6, 3.5), (0.5, 0.6), (-0.6, -0.1)]


def extractor_for(rig, fit_geometry=None):
    """An extractor for the rig; it fits with the rig's own geometry unless told otherwise."""
    sensors = rig.sensors
    bg = world_points([SensorShot(i, 0.0, rig.shoot(i, None, None)) for i in range(len(sensors))], sensors)
    return ArmExtractor({i: s.T_world_sensor for i, s in enumerate(sensors)}, bg, fit_geometry or rig.geo)


def wrapped_deg(a, b):
    return abs(math.degrees((a - b + math.pi) % (2 * math.pi) - math.pi))


def static_errors(rig, poses=POSES, fit_geometry=None):
    ex = extractor_for(rig, fit_geometry)
    errs = []
    for p1, p2 in poses:
        shots = [SensorShot(i, s.trigger_offset, rig.shoot(i, p1, p2)) for i, s in enumerate(rig.sensors)]
        ex.last = None
        e = ex.process(shots)
        assert e.valid and math.isfinite(e.phi1) and math.isfinite(e.phi2)
        errs.append(max(wrapped_deg(e.phi1, p1), wrapped_deg(e.phi2, p2)))
    return errs


def one_scene_ranges(rig, i, phi1, phi2):
    """Sensor i's ranges from one scene holding the static meshes and every moving part
    placed at the pose: the straightforward rendering the rig's per-part casts must equal."""
    scene = o3d.t.geometry.RaycastingScene()
    for m in static_meshes(rig.opts):
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    for part, (R, p) in zip(rig._arm.parts, rig._arm.poses(phi1, phi2), strict=True):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        mesh = o3d.t.geometry.TriangleMesh.from_legacy(o3d.geometry.TriangleMesh(part.mesh).transform(T))
        scene.add_triangles(mesh)
    rays = rig._make_rays(rig.sensors[i])
    d = np.linalg.norm(rays.numpy().reshape(-1, 6)[:, 3:], axis=1)
    return scene.cast_rays(rays)["t_hit"].numpy().ravel() * d


@pytest.mark.parametrize("geo", [ArmGeometry(), ArmGeometry(r_payload=0.05), ArmGeometry(r_link=0.0)])
def test_per_part_casts_equal_one_scene_with_the_arm_placed(geo):
    """Each moving part is cast in its body frame with the rays moved there, only for the rays
    near its capsule: every ray's range equals the one-scene rendering's to 1e-5 m (float32
    rays over ~2 m), hits and misses alike."""
    rig = Rig(layout(8), geo, SceneOptions(), 0.0, 0)
    rng = np.random.default_rng(5)
    for phi1, phi2 in POSES + [tuple(x) for x in rng.uniform(-0.5, 3.6, (6, 2))]:
        for i in range(8):
            t, _ = rig._hits(i, phi1, phi2)
            ref = one_scene_ranges(rig, i, phi1, phi2)
            assert np.array_equal(np.isfinite(t), np.isfinite(ref))
            ok = np.isfinite(ref)
            assert np.max(np.abs(t[ok] - ref[ok])) < 1e-5


def test_static_pose_within_half_a_degree_with_8_sensors():
    """5 mm range noise, the cobot link on the arm: each pose within 0.5 deg (the issue)."""
    errs = static_errors(Rig(layout(8), noise_sigma=0.005, seed=2))
    assert max(errs) < 0.5, errs


def test_four_sensors_and_a_dead_sensor_within_a_degree():
    assert max(static_errors(Rig(layout(4), noise_sigma=0.005, seed=3))) < 1.0
    assert max(static_errors(Rig(layout(8), noise_sigma=0.005, seed=4, dead_sensors=(2,)))) < 1.0


def test_occluding_link_is_modelled():
    """Without the link in the fit model, its points pull the fit; with it, they do not."""
    rig = Rig(layout(8), noise_sigma=0.0, seed=5)
    with_model = static_errors(rig)
    same_scene = Rig(layout(8), noise_sigma=0.0, seed=5)
    without_model = static_errors(same_scene, fit_geometry=ArmGeometry(r_link=0.0))   # the fit ignores the link
    assert max(with_model) < 0.2 and max(without_model) > 2 * max(with_model)


def test_empty_frame_and_dead_rig_hold_the_last_estimate():
    rig = Rig(layout(8), noise_sigma=0.005, seed=6)
    ex = extractor_for(rig)
    good = ex.process([SensorShot(i, 0.0, rig.shoot(i, 0.4, 0.9)) for i in range(8)])
    assert good.valid
    empty = ex.process([SensorShot(i, 0.033, np.zeros((0, 3))) for i in range(8)])
    assert not empty.valid and (empty.phi1, empty.phi2) == (good.phi1, good.phi2)
    nothing = ex.process([])
    assert not nothing.valid and math.isfinite(nothing.phi1)
    fresh = extractor_for(rig).process([])       # no estimate ever: zeros, never NaN
    assert not fresh.valid and (fresh.phi1, fresh.phi2) == (0.0, 0.0)


@pytest.mark.slow   # ray casting and ICP over many poses
def test_icp_recovers_perturbed_extrinsics():
    """Extrinsics off by 2 cm and 2 deg: ICP on target scans brings each back within
    2 mm and 0.2 deg (the issue)."""
    true = layout(8)
    rough = cal.perturb(true, 0.02, 2.0, seed=3)
    scans = cal.calibration_scans(true, 0.005, seed=4, shots=8, resolution=(320, 240))
    refined = cal.refine(rough, scans)
    for t, r0, r in zip(true, rough, refined, strict=False):
        assert cal.pose_error(t.T_world_sensor, r0.T_world_sensor)[0] == pytest.approx(0.02)
        dt, da = cal.pose_error(t.T_world_sensor, r.T_world_sensor)
        assert dt < 0.002 and da < 0.2, (t.name, dt, da)


def test_calibration_file_roundtrip_and_errors(tmp_path):
    sensors = layout(4)
    back = cal.load(cal.save(tmp_path / "c.json", sensors))
    for a, b in zip(sensors, back, strict=False):
        assert np.array_equal(a.T_world_sensor, b.T_world_sensor) and a.trigger_offset == b.trigger_offset
    (tmp_path / "bad.json").write_text('{"sensors": [{"name": "x"}]}')
    with pytest.raises(ValueError, match="bad.json: not a rig calibration file"):
        cal.load(tmp_path / "bad.json")


def trajectory(t):
    return 0.3 + 0.8 * math.sin(1.3 * t), 0.9 + 0.6 * math.sin(1.1 * t + 0.5)


def test_write_then_replay_gives_identical_estimates(tmp_path):
    rig = Rig(layout(8, 96, 72), noise_sigma=0.005, seed=8, dead_sensors=(5,))
    writer = ReplayWriter(tmp_path / "rec", rig.sensors)
    live = LidarPipeline(SimulatedRig(rig, writer), {"geometry": rig.geo})
    a = []
    for k in range(400):                      # 0.4 s at 1 ms: 12 frames
        t = k * 1e-3
        out = live.step(t, *trajectory(t))
        if out:
            a.append(out.estimate)
    writer.close()
    replay = LidarPipeline(ReplayedRig(ReplayReader(tmp_path / "rec")), {"geometry": rig.geo})
    b = []
    for k in range(400):
        out = replay.step(k * 1e-3)
        if out:
            b.append(out.estimate)
    assert len(a) == len(b) == 12
    assert a == b                                 # bit for bit
    assert all(e.valid for e in a)


def test_lidar_fmu_with_a_dead_sensor(project_fmus):
    """Through fmpy: a failed sensor, the estimates stay valid and finite; held between frames."""
    h = FmuHarness(project_fmus / "Lidar.fmu", ["phi1", "phi2"],
                   ["phi1_est", "phi2_est", "valid", "n_points", "latency", "x_hand_est"],
                   {"dead_sensor": 3, "width": 96, "height": 72})
    outs = [h.step(1e-3, phi1=0.7, phi2=1.2) for _ in range(120)]
    h.close()
    last = outs[-1]
    assert last["valid"] and abs(math.degrees(last["phi1_est"] - 0.7)) < 1.0
    assert all(math.isfinite(o["phi1_est"]) for o in outs)
    changes = sum(1 for a, b in zip(outs, outs[1:], strict=False) if a["phi1_est"] != b["phi1_est"])
    assert 2 <= changes <= 4                      # 30 Hz over 0.12 s: 3 new frames
    assert 0 < last["latency"] < 1 / 30
