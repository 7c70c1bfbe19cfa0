"""PNG plots of a run with the LiDAR rig (a `Lidar` component): one merged frame
coloured by sensor with the fitted arm (lidar_frame.png) and the angles the rig
hands out, held frame estimates and predicted-to-now, against the true ones, with
the task phase estimate against Task.phase where recorded (lidar_angles.png).

The run records the rig's outputs, not its point clouds: the frame is rendered
again from the run's recorded true pose at each sensor's shot time, with the
rig's parameters as the scenario sets them (layout, resolution, noise, failed
sensors), and fitted by the same extractor. Its range noise is a fresh draw, so it
is a frame like the run's, not the run's own one (the title says so).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .plots import _has, plt, save_figure

FRAME_FROM = 2.0   # s: the frame is the one of the fastest motion after this (the arm lifting)


def draw_frame(path: Path, shots, estimate, sensors, geometry, title: str) -> Path:
    """The merged cloud of `shots` (models.lidar.extraction.SensorShot) coloured by sensor,
    3-D and near the arm plane, with the chain `estimate` fitted."""
    from matplotlib.lines import Line2D

    from models.lidar.extraction import merge
    cloud = merge(shots, {i: s.T_world_sensor for i, s in enumerate(sensors)})
    P = cloud.point.positions.numpy()
    S = cloud.point.sensor.numpy().ravel()
    near = np.einsum("ij,ij->i", P, P) < 1.0 ** 2
    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for i in range(len(sensors)):
        m = near & (S == i)
        ax.scatter(P[m, 0], P[m, 1], P[m, 2], s=0.5)
    pts = estimate.points(geometry)
    chain = np.array([[0, 0, 0], [pts.x_elbow, 0, pts.z_elbow], [pts.x_hand, 0, pts.z_hand]])
    ax.plot(chain[:, 0], chain[:, 1], chain[:, 2], "k-o", lw=2.5, ms=4)
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)", title=title)
    # proxy handles: 3-D artists make legend markers of unpredictable size
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    handles = [Line2D([], [], ls="", marker="o", ms=4, color=colours[i % len(colours)], label=s.name)
               for i, s in enumerate(sensors)]
    handles.append(Line2D([], [], color="k", marker="o", ms=4, lw=2.5, label="fitted arm"))
    fig.legend(handles=handles, fontsize=7, loc="lower center", ncol=len(handles))
    ax2 = fig.add_subplot(1, 2, 2)
    band = near & (np.abs(P[:, 1]) < 0.1)
    for i in range(len(sensors)):
        m = band & (S == i)
        ax2.scatter(P[m, 0], P[m, 2], s=0.5)
    ax2.plot(chain[:, 0], chain[:, 2], "k-o", lw=2.5)
    ax2.set(xlabel="x (m)", ylabel="z (m)", title="points near the arm plane, fitted chain", aspect="equal")
    fig.tight_layout(rect=(0, 0.06, 1, 1))   # room for the legend below
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def rerendered_frame(result, params: dict):
    """(shots, estimate, sensors, geometry, time) of a frame rendered from the recorded pose."""
    from models.lidar.extraction import SensorShot
    from models.lidar.pipeline import LidarPipeline, SimulatedRig
    from models.lidar.rig import ArmGeometry, Rig, layout
    t, p1, p2 = (np.asarray(result[c]) for c in ("time", "Arm.phi1", "Arm.phi2"))
    geo = ArmGeometry(a_contact=params.get("a_contact", ArmGeometry.a_contact),
                      r_payload=params.get("payload_radius", 0.0),
                      r_link=ArmGeometry.r_link if params.get("cobot_link", True) else 0.0)
    sensors = layout(int(params.get("layout", 8)), int(params.get("width", 160)), int(params.get("height", 120)))
    mask = int(params.get("failed_sensors", 0))
    dead = {k for k in range(len(sensors)) if mask >> k & 1}
    if params.get("dead_sensor", -1) >= 0:
        dead.add(int(params["dead_sensor"]))
    rig = Rig(sensors, geo, None, params.get("noise_sigma", 0.005), int(params.get("seed", 0)), tuple(dead))
    rate = np.abs(np.gradient(p1, t)) if len(t) > 2 else np.zeros(len(t))
    later = t >= min(FRAME_FROM, t[-1] / 2)
    t_frame = float(t[later][np.argmax(rate[later])]) if later.any() else float(t[0])
    k0 = int(np.floor(t_frame * 30.0))
    start = k0 / 30.0
    shots = []
    for i, s in enumerate(sensors):
        ts = start + s.trigger_offset
        shots.append(SensorShot(i, ts, rig.shoot(i, float(np.interp(ts, t, p1)), float(np.interp(ts, t, p2)))))
    extractor = LidarPipeline(SimulatedRig(rig), {"geometry": geo}).extractor
    return shots, extractor.process(shots), sensors, geo, start


def plot_lidar(result, out: Path, title: str, params: dict | None) -> list[Path]:
    """The rig's plots of a run that has a Lidar component (params: its scenario parameters)."""
    written = []
    if params is not None and _has(result, "Arm.phi1", "Arm.phi2") and len(result) > 10:
        shots, est, sensors, geo, t0 = rerendered_frame(result, params)
        written.append(draw_frame(out / "lidar_frame.png", shots, est, sensors, geo,
                                  f"{title}: a frame at {t0:.3f} s (rendered again from the run's pose)"))
    if _has(result, "Arm.phi1", "Lidar.phi1_est"):
        phase = _has(result, "Lidar.phase", "Task.phase")
        fig, axes = plt.subplots(3 + phase, 1, figsize=(11, 9 + 2 * phase), sharex=True)
        t = result["time"]
        for ax, j in zip(axes[:2], (1, 2), strict=False):
            ax.plot(t, np.degrees(result[f"Arm.phi{j}"]), "k", lw=1.5, label=f"true phi{j}")
            ax.plot(t, np.degrees(result[f"Lidar.phi{j}_est"]), lw=0.8, label="frame estimate, as held")
            if _has(result, f"Lidar.phi{j}_pred"):
                ax.plot(t, np.degrees(result[f"Lidar.phi{j}_pred"]), "--", lw=0.8, label="predicted to now")
            ax.set(ylabel=f"phi{j} (deg)")
        axes[0].set(title=f"{title}: LiDAR angles vs true (every step)")
        for j in (1, 2):
            axes[2].plot(t, np.degrees(result[f"Lidar.phi{j}_est"] - result[f"Arm.phi{j}"]), lw=0.6,
                         label=f"phi{j} held estimate - true")
            if _has(result, f"Lidar.phi{j}_pred"):
                axes[2].plot(t, np.degrees(result[f"Lidar.phi{j}_pred"] - result[f"Arm.phi{j}"]), lw=0.8,
                             label=f"phi{j} predicted - true")
        # before the first frame there is no estimate (zeros): the limits from the errors after it
        seen = np.cumsum(result["Lidar.valid"] > 0) > 0 if _has(result, "Lidar.valid") else t > 0.1
        kinds = ("est", "pred") if _has(result, "Lidar.phi1_pred", "Lidar.phi2_pred") else ("est",)
        errs = [np.degrees(result[f"Lidar.phi{j}_{kind}"][seen] - result[f"Arm.phi{j}"][seen])
                for j in (1, 2) for kind in kinds]
        if errs and len(errs[0]):
            top = 1.1 * max(float(np.abs(e).max()) for e in errs)
            axes[2].set_ylim(-top, top)
        axes[2].set(ylabel="error (deg)")
        if phase:
            axes[3].plot(t, result["Task.phase"], "k", lw=1.2, label="Task.phase (true)")
            axes[3].plot(t, result["Lidar.phase"], "--", lw=1.0, label="Lidar.phase (estimated)")
            if _has(result, "Lidar.phase_status"):
                axes[3].plot(t, 0.5 * result["Lidar.phase_status"], ":", lw=1.0, label="phase_status / 2")
            axes[3].set(ylabel="phase (cycles)")
        axes[-1].set(xlabel="time (s)")
        for ax in axes:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, ncol=3, loc="best")
        written.append(save_figure(fig, out / "lidar_angles.png"))
    return written
