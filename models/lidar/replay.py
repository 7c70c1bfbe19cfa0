"""Recorded rig data on disk: the format real L515 recordings are converted to, and the
one the virtual rig writes, so the extractor cannot tell the two apart.

    DIR/calibration.json          extrinsics and intrinsics (models.lidar.calibration)
    DIR/background/sensor_I.ply   each sensor's view of the empty scene (sensor frame)
    DIR/frames.csv                frame,sensor,time,file   (time in s; file empty = no return)
    DIR/frames/FFFFFF_sI.ply      one shot: the sensor's points in its own frame, float64

Point files may also be .pcd; everything is read and written with Open3D.
"""
from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import numpy as np
import open3d as o3d

from . import calibration
from .extraction import SensorShot
from .rig import SensorSpec


def _write_points(path: Path, pts: np.ndarray) -> bool:
    if len(pts) == 0:
        return False
    pc = o3d.t.geometry.PointCloud()
    pc.point.positions = o3d.core.Tensor(np.ascontiguousarray(pts, dtype=np.float64))
    if not o3d.t.io.write_point_cloud(str(path), pc, write_ascii=False):
        raise OSError(f"{path}: could not write point cloud")
    return True


def _read_points(path: Path) -> np.ndarray:
    if not path.is_file():
        raise ValueError(f"{path}: point file not found")
    pc = o3d.t.io.read_point_cloud(str(path))
    if "positions" not in pc.point:
        return np.zeros((0, 3))
    return pc.point.positions.numpy().astype(np.float64)


class ReplayWriter:
    def __init__(self, directory: str | Path, sensors: list[SensorSpec]):
        self.dir = Path(directory)
        (self.dir / "frames").mkdir(parents=True, exist_ok=True)
        (self.dir / "background").mkdir(exist_ok=True)
        calibration.save(self.dir / "calibration.json", sensors)
        self._index = open(self.dir / "frames.csv", "w", newline="")
        self._csv = csv.writer(self._index)
        self._csv.writerow(["frame", "sensor", "time", "file"])

    def background(self, shots: list[SensorShot]) -> None:
        for s in shots:
            _write_points(self.dir / "background" / f"sensor_{s.sensor}.ply", s.points)

    def frame(self, k: int, shots: list[SensorShot]) -> None:
        for s in shots:
            name = f"frames/{k:06d}_s{s.sensor}.ply"
            written = _write_points(self.dir / name, s.points)
            self._csv.writerow([k, s.sensor, repr(float(s.time)), name if written else ""])
        self._index.flush()

    def close(self) -> None:
        self._index.close()


class ReplayReader:
    def __init__(self, directory: str | Path):
        self.dir = Path(directory)
        if not self.dir.is_dir():
            raise ValueError(f"{self.dir}: replay directory not found")
        self.sensors = calibration.load(self.dir / "calibration.json")
        index = self.dir / "frames.csv"
        if not index.is_file():
            raise ValueError(f"{index}: not found (expected frame,sensor,time,file)")
        self.frames: dict[int, list[tuple[int, float, str]]] = defaultdict(list)
        with open(index, newline="") as f:
            rows = csv.DictReader(f)
            if rows.fieldnames != ["frame", "sensor", "time", "file"]:
                raise ValueError(f"{index}: header must be frame,sensor,time,file")
            for j, r in enumerate(rows):
                try:
                    self.frames[int(r["frame"])].append((int(r["sensor"]), float(r["time"]), r["file"]))
                except ValueError:
                    raise ValueError(f"{index}: line {j + 2}: frame and sensor must be integers, time a number") from None

    def background(self) -> list[SensorShot]:
        out = []
        for i in range(len(self.sensors)):
            for ext in ("ply", "pcd"):
                p = self.dir / "background" / f"sensor_{i}.{ext}"
                if p.is_file():
                    out.append(SensorShot(i, 0.0, _read_points(p)))
                    break
        return out

    def shot(self, sensor: int, time: float, file: str) -> SensorShot:
        return SensorShot(sensor, time, _read_points(self.dir / file) if file else np.zeros((0, 3)))

    def frame(self, k: int) -> list[SensorShot]:
        return [self.shot(*row) for row in self.frames.get(k, [])]
