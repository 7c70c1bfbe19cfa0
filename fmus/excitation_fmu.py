"""Excitation FMU: a perturbation force for identification experiments (models.excitation)."""
from fmus.fmu_base import PortSlave, output, parameter
from models.excitation import PRBS, Multisine


class Excitation(PortSlave):
    description = "Perturbation signal generator (PRBS or multisine) for identification experiments"
    ports = (
        parameter("kind", 0, "", "0 PRBS, 1 multisine"),
        parameter("amplitude", 15.0, "N", "PRBS level / multisine peak around the offset"),
        parameter("offset", 20.0, "N", "mean of the signal"),
        parameter("clock", 0.05, "s", "PRBS switching interval"),
        parameter("f_min", 0.1, "Hz", "multisine lowest frequency"),
        parameter("f_max", 5.0, "Hz", "multisine highest frequency"),
        parameter("period", 20.0, "s", "multisine period (frequency grid 1/period)"),
        parameter("seed", 0, "", "random seed of the sequence / phases"),
        parameter("t_on", 0.0, "s", "the signal is `offset` before this time"),
        output("F_cmd", "N", "perturbation force"),
    )

    def setup(self):
        v, i = self.values, self.idx
        if v[i.kind] == 0:
            self.signal = PRBS(v[i.amplitude], v[i.offset], v[i.clock], v[i.seed])
        elif v[i.kind] == 1:
            self.signal = Multisine(v[i.amplitude], v[i.offset], v[i.f_min], v[i.f_max], v[i.period], v[i.seed])
        else:
            raise ValueError(f"kind = {v[i.kind]}: expected 0 (PRBS) or 1 (multisine)")
        self._publish(self.time)

    def _publish(self, t):
        v, i = self.values, self.idx
        v[i.F_cmd] = self.signal.at(t) if t >= v[i.t_on] else v[i.offset]

    def step(self, t, dt):
        self._publish(t)   # the value held over [t, t + dt)
