"""The rig running in time: sensors fire at their trigger instants, each frame is
merged and the arm extracted when its last sensor has fired, and the estimate is
published `processing_time` later (the extraction's real-time budget: a real rig
cannot hand out a frame's pose the instant its last sensor fired), then held until
the next one. The source is the virtual rig or a recording (replay); the
extraction is the same for both.

Time: `step(t, ..., dt)` fires the sensors due at t (with the pose of t) and
publishes what is ready by the end of the step, t + dt, the time its outputs are
read at; `Output.latency` is then the age of the data at publication.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .extraction import ArmExtractor, Estimate, SensorShot
from .replay import ReplayReader, ReplayWriter
from .rig import FRAME_RATE_HZ, Rig, SensorSpec, transform_points


def world_points(shots: list[SensorShot], sensors: list[SensorSpec]) -> np.ndarray:
    pts = [transform_points(sensors[s.sensor].T_world_sensor, s.points) for s in shots if len(s.points)]
    return np.vstack(pts) if pts else np.zeros((0, 3))


@dataclass
class Output:
    estimate: Estimate
    t_published: float

    @property
    def latency(self) -> float:
        return self.t_published - self.estimate.t_ref


class SimulatedRig:
    """Frames from the virtual rig; optionally written to a replay directory."""

    def __init__(self, rig: Rig, record: ReplayWriter | None = None):
        self.rig, self.record = rig, record
        self.sensors = rig.sensors
        self.period = 1.0 / FRAME_RATE_HZ
        self._frame, self._shots, self._next_sensor = 0, [], 0

    def background(self) -> list[SensorShot]:
        shots = [SensorShot(i, 0.0, self.rig.shoot(i, None, None)) for i in range(len(self.sensors))]
        if self.record:
            self.record.background(shots)
        return shots

    def advance(self, t: float, phi1: float, phi2: float) -> list[SensorShot] | None:
        """Fire every sensor whose trigger time has come (the pose of now, stamped now);
        a finished frame's shots when its last sensor fired."""
        done = None
        while True:
            i = self._next_sensor
            if t + 1e-9 < self._frame * self.period + self.sensors[i].trigger_offset:
                return done
            self._shots.append(SensorShot(i, t, self.rig.shoot(i, phi1, phi2)))
            self._next_sensor += 1
            if self._next_sensor == len(self.sensors):
                done, self._shots = self._shots, []
                if self.record:
                    self.record.frame(self._frame, done)
                self._frame += 1
                self._next_sensor = 0


class ReplayedRig:
    """Frames from a recording, delivered when the simulation reaches their last shot's time."""

    def __init__(self, reader: ReplayReader):
        self.reader = reader
        self.sensors = reader.sensors
        self._order = sorted(reader.frames)
        self._ends = [max(r[1] for r in reader.frames[k]) for k in self._order]   # each frame's last shot time
        self._pos = 0

    def background(self) -> list[SensorShot]:
        return self.reader.background()

    def advance(self, t: float, phi1: float, phi2: float) -> list[SensorShot] | None:
        done = None
        while self._pos < len(self._order) and t + 1e-9 >= self._ends[self._pos]:
            done = self.reader.frame(self._order[self._pos])
            self._pos += 1
        return done


PROCESSING_TIME = 0.010   # s, the default publication delay: the extraction's p95 on one core (bench_lidar)


class LidarPipeline:
    def __init__(self, source: SimulatedRig | ReplayedRig, extractor_kw: dict | None = None,
                 processing_time: float = 0.0):
        if not (math.isfinite(processing_time) and processing_time >= 0.0):
            raise ValueError(f"processing_time = {processing_time}: expected a finite time >= 0 s")
        self.source = source
        sensors = source.sensors
        bg = world_points(source.background(), sensors)
        calib = {i: s.T_world_sensor for i, s in enumerate(sensors)}
        self.extractor = ArmExtractor(calib, bg, **(extractor_kw or {}))
        self.processing_time = processing_time
        self.output: Output | None = None
        self._pending: deque[tuple[float, Estimate]] = deque()   # (ready at, estimate), oldest first

    def step(self, t: float, phi1: float = math.nan, phi2: float = math.nan, dt: float = 0.0) -> Output | None:
        """Fire the sensors due at t; the newest output published by t + dt (None: none new)."""
        shots = self.source.advance(t, phi1, phi2)
        if shots is not None:   # the estimate refers to the frame's mean shot time
            self._pending.append((t + self.processing_time, self.extractor.process(shots)))
        new = None
        while self._pending and self._pending[0][0] <= t + dt + 1e-9:
            new = self.output = Output(self._pending.popleft()[1], t + dt)
        return new
