"""PNG plots of a run: angles, hand path, shoulder torque, support force; with a Lidar
component, its frame and angles (cosim/lidar_plots.py).

Each plot is drawn only if its columns were recorded; the names follow the
test-stand system's slots (Arm, Task, Muscles, Cobot). A run of more than
MAX_POINTS rows is drawn from every k-th row (k the smallest that brings it
under MAX_POINTS; the titles say so): a plot cannot show more, and memory then
holds only the plotted columns at that stride.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _has(result, *cols):
    return all(c in result.dtype.names for c in cols)


def save_figure(fig, path: Path) -> Path:
    """Write a figure as PNG and release it."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _time_plot(result, out: Path, name: str, title: str, ylabel: str, lines) -> Path | None:
    """One figure over time: `lines` are (column, label, matplotlib style keywords) drawn where recorded;
    None if the first (main) column was not recorded."""
    if not _has(result, lines[0][0]):
        return None
    fig, ax = plt.subplots(figsize=(8, 4))
    for col, label, style in lines:
        if _has(result, col):
            ax.plot(result["time"], result[col], label=label, **style)
    ax.set(xlabel="time (s)", ylabel=ylabel, title=title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, out / name)


MAX_POINTS = 200_000
PLOTTED = ("Arm.phi1", "Arm.phi2", "Task.phi1_ref", "Task.phi2_ref", "Arm.x_hand", "Arm.z_hand", "Task.x_hand_ref",
           "Task.z_hand_ref", "Task.M1", "Muscles.M2", "Cobot.F_sup", "Cobot.F_demand", "Task.phase",
           "Lidar.phi1_est", "Lidar.phi2_est", "Lidar.phi1_pred", "Lidar.phi2_pred", "Lidar.phase",
           "Lidar.phase_status", "Lidar.valid")


def thinned(result, max_points: int = MAX_POINTS) -> tuple[np.ndarray, int]:
    """(the plotted columns of every k-th row, k); the result itself when it is short enough
    and in memory. `result`: a structured array or a cosim.observers.SpooledResult."""
    k = max(1, -(-len(result) // max_points))
    if k == 1 and isinstance(result, np.ndarray):
        return result, 1
    names = ["time"] + [n for n in PLOTTED if n in result.dtype.names]
    out = np.empty(-(-len(result) // k), dtype=[(n, np.float64) for n in names])
    for n in names:
        out[n] = result[n][::k]
    return out, k


def plot_run(result, out: Path, title: str, lidar: dict | None = None) -> list[Path]:
    """The run's PNGs; `lidar`: the parameters the scenario gives its Lidar component, if it has
    one (cosim/lidar_plots.py draws the rig's frame and angles)."""
    result, k = thinned(result)
    if k > 1:
        title = f"{title} (every {k}th sample)"
    main: dict[str, Any] = {}
    ref, thin = {"ls": "--", "lw": 0.8}, {"lw": 0.8}
    written = [_time_plot(result, out, "angles.png", f"{title}: segment angles",
                          "angle from downward vertical (rad)",
                          [("Arm.phi1", "phi1 upper arm", main), ("Arm.phi2", "phi2 forearm", main),
                           ("Task.phi1_ref", "phi1 ref", ref), ("Task.phi2_ref", "phi2 ref", ref)])]
    if _has(result, "Arm.x_hand", "Arm.z_hand"):
        fig, ax = plt.subplots(figsize=(5, 5))
        if _has(result, "Task.x_hand_ref", "Task.z_hand_ref"):
            ax.plot(result["Task.x_hand_ref"], result["Task.z_hand_ref"], "k--", lw=0.8, label="reference")
        ax.plot(result["Arm.x_hand"], result["Arm.z_hand"], lw=1.0, label="hand")
        ax.plot([0], [0], "ko", label="shoulder")
        ax.set(xlabel="x (m)", ylabel="z (m)", title=f"{title}: hand path", aspect="equal")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        written.append(save_figure(fig, out / "hand_path.png"))
    written.append(_time_plot(result, out, "shoulder_torque.png", f"{title}: shoulder torque M1", "torque (N·m)",
                              [("Task.M1", "M1 shoulder (servo)", main), ("Muscles.M2", "M2 elbow (muscles)", thin)]))
    written.append(_time_plot(result, out, "support_force.png", f"{title}: support force", "force (N)",
                              [("Cobot.F_sup", "F_sup (applied)", main), ("Cobot.F_demand", "demand", ref)]))
    if lidar is not None or _has(result, "Lidar.phi1_est"):
        from .lidar_plots import plot_lidar
        written += plot_lidar(result, out, title, lidar)
    return [w for w in written if w is not None]
