"""PNG plots of a run: angles, hand path, shoulder torque, support force.

Each plot is drawn only if its columns were recorded; the names follow the
test-stand system's slots (Arm, Task, Muscles, Cobot).
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _has(result, *cols):
    return all(c in result.dtype.names for c in cols)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_run(result: np.ndarray, out: Path, title: str) -> list[Path]:
    t = result["time"]
    written = []
    if _has(result, "Arm.phi1", "Arm.phi2"):
        fig, ax = plt.subplots(figsize=(8, 4))
        for col, label in (("Arm.phi1", "phi1 upper arm"), ("Arm.phi2", "phi2 forearm")):
            ax.plot(t, result[col], label=label)
        for col, label in (("Task.phi1_ref", "phi1 ref"), ("Task.phi2_ref", "phi2 ref")):
            if _has(result, col):
                ax.plot(t, result[col], "--", lw=0.8, label=label)
        ax.set(xlabel="time (s)", ylabel="angle from downward vertical (rad)", title=f"{title}: segment angles")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        written.append(_save(fig, out / "angles.png"))
    if _has(result, "Arm.x_hand", "Arm.z_hand"):
        fig, ax = plt.subplots(figsize=(5, 5))
        if _has(result, "Task.x_hand_ref", "Task.z_hand_ref"):
            ax.plot(result["Task.x_hand_ref"], result["Task.z_hand_ref"], "k--", lw=0.8, label="reference")
        ax.plot(result["Arm.x_hand"], result["Arm.z_hand"], lw=1.0, label="hand")
        ax.plot([0], [0], "ko", label="shoulder")
        ax.set(xlabel="x (m)", ylabel="z (m)", title=f"{title}: hand path", aspect="equal")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        written.append(_save(fig, out / "hand_path.png"))
    if _has(result, "Task.M1"):
        fig, ax = plt.subplots(figsize=(8, 4))
        ax.plot(t, result["Task.M1"], label="M1 shoulder (servo)")
        if _has(result, "Muscles.M2"):
            ax.plot(t, result["Muscles.M2"], lw=0.8, label="M2 elbow (muscles)")
        ax.set(xlabel="time (s)", ylabel="torque (N·m)", title=f"{title}: shoulder torque M1")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        written.append(_save(fig, out / "shoulder_torque.png"))
    if _has(result, "Cobot.F_sup"):
        fig, ax = plt.subplots(figsize=(8, 4))
        ax.plot(t, result["Cobot.F_sup"], label="F_sup (applied)")
        if _has(result, "Cobot.F_demand"):
            ax.plot(t, result["Cobot.F_demand"], "--", lw=0.8, label="demand")
        ax.set(xlabel="time (s)", ylabel="force (N)", title=f"{title}: support force")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        written.append(_save(fig, out / "support_force.png"))
    return written
