"""Playback FMU: a recorded signal from a CSV as an output (models.playback)."""
from fmus.fmu_base import PortSlave, output, parameter
from models.playback import Playback as Signal


class Playback(PortSlave):
    description = "Plays back one column of a CSV time series (linear interpolation, end values held)"
    ports = (
        parameter("file", "", "", "CSV with a time column (s) and the signal column"),
        parameter("column", "value", "", "name of the signal column"),
        parameter("gain", 1.0, "1", "scale applied to the signal"),
        parameter("offset", 0.0, None, "added after scaling, in the signal's unit"),
        parameter("time_shift", 0.0, "s", "the output at t is the recording at t + time_shift"),
        output("y", None, "the played-back signal, in the unit of the recorded column"),
    )

    def setup(self):
        v, i = self.values, self.idx
        if not v[i.file]:
            raise ValueError("parameter file is empty: name the CSV to play back")
        self.signal = Signal.from_csv(v[i.file], v[i.column])
        self._out(self.time)

    def _out(self, t):
        v, i = self.values, self.idx
        v[i.y] = v[i.offset] + v[i.gain] * self.signal.at(t + v[i.time_shift])

    def step(self, t, dt):
        self._out(t)
