"""Controller FMU: HAVOK-MPC of the shoulder torque through the cobot's force (models.mpc).

The master may step it faster than its sample period (e.g. at the arm's 1 ms):
it averages M1_meas over each sample period, as the surrogate was identified
from block means, decides a command at every sample instant and holds F_cmd.

F_cmd is finite and in [0, F_cap], within rate_limit of the last command, by
construction (models/mpc): a Real parameter that is not finite, or out of its
range, and a model file with NaN or infinite arrays are refused at
initialisation (an FMU error naming the parameter or model_file); M1_meas values
that are not finite or outside [M1_plausible_min, M1_plausible_max] never enter
the MPC's memory (status 3, 4).
"""
import math
import re
from pathlib import Path

from fmus.fmu_base import PortSlave, input_port, output, parameter
from models.mpc import MpcSettings, SampledMPC
from models.sysid import load_model

BUNDLED_MODEL = "mpc_model.npz"   # placed in resources/ by build_fmus.py
# MpcSettings field -> its port, where the names differ (the messages of MpcSettings.check name fields)
SETTING_PORTS = {name: port for name, port in MpcSettings.port_names().items() if name != port}

# the MPC's settings as parameters, from their one declaration (models/mpc/settings.py)
PORTS = (
    parameter("model_file", "", "", "surrogate model (.npz from cosim identify); empty = the bundled one"),
    parameter("sample_period", 0.01, "s", "controller sample period; must equal the model's sample period"),
    *(parameter(s.port, s.default, s.unit, s.description) for s in MpcSettings.table() if s.port),
    input_port("M1_meas", 0.0, "N.m", "measured shoulder torque"),
    input_port("M1_ref", -3.0, "N.m", "shoulder torque reference (constant)"),
    input_port("phase", 0.0, "1", "task phase, the fraction of the task cycle in [0, 1) (Task.phase): indexes the "
                                  "periodic memory with phase_source = 1"),
    input_port("phase_valid", 1, "", "1: the phase input is valid; 0: it is not (e.g. Lidar.phase_valid: the LiDAR's "
                                     "phase estimate not locked). With phase_source = 1, at a sample instant with 0 "
                                     "the memory's phase does not advance and, once the MPC has had its state, the "
                                     "command ramps to zero (status 5); before, the warm-up feedback commands"),
    output("F_cmd", "N", "support force command for the cobot, in [0, F_cap]"),
    output("status", "", "0 ok, 1 warming up (window not yet full: the warm-up feedback commands), "
                         "2 no usable command (every QP solve attempt failed, or the command was not finite): the "
                         "command ramps to zero; 3 a value of M1_meas in this sample period, or M1_ref, was not "
                         "finite, 4 the same outside [M1_plausible_min, M1_plausible_max] (3 wins; 3 and 4 take "
                         "precedence over 0-2): the rejected M1_meas values are left out of the MPC's memory (the "
                         "last good sample is held if none is left) and the MPC goes on; the command ramps to zero "
                         "while M1_ref is rejected and after more than one sample period in a row without a good "
                         "M1_meas; 5 the phase input flagged not valid (phase_valid = 0, phase_source = 1): the "
                         "command ramps to zero", start=1),
    output("solve_time", "s", "wall time of the last MPC step's QP solves (all attempts)"),
    output("settled", "", "1 while the MPC learns at the settled weights (slowly), 0 while fast", start=0),
)


def settings_from(values, idx) -> MpcSettings:
    return MpcSettings.from_ports(lambda port: values[getattr(idx, port)])


class Controller(PortSlave):
    description = ("HAVOK-MPC: linear MPC on the identified delay-DMDc surrogate (state = window of measurements, "
                   "no observer), QP by casadi qrqp; commands the cobot's support force to hold M1 at M1_ref")
    ports = PORTS

    def setup(self):
        v, i = self.values, self.idx
        for k, port in enumerate(self.ports):   # NaN passes comparisons unnoticed: refuse it first
            if port.causality == "parameter" and isinstance(port.start, float) and not math.isfinite(v[k]):
                raise ValueError(f"parameter {port.name} = {v[k]}: must be finite")
        path = v[i.model_file] or str(Path(self.resources) / BUNDLED_MODEL)
        try:
            model = load_model(path)
        except ValueError as e:
            raise ValueError(f"model_file: {e}") from None
        if not abs(model.dt - v[i.sample_period]) <= 1e-9:
            raise ValueError(f"sample_period {v[i.sample_period]} s differs from the model's {model.dt} s ({path})")
        try:
            self.control = SampledMPC(model, settings_from(v, i), t0=self.time)
        except ValueError as e:   # named as the parameters are here
            raise ValueError(re.sub(r"\b(" + "|".join(SETTING_PORTS) + r")\b",
                                    lambda m: SETTING_PORTS[m.group(1)], str(e))) from None
        v[i.status] = int(self.control.status)

    def step(self, t, dt):
        v, i = self.values, self.idx
        v[i.F_cmd] = self.control.step(t, v[i.M1_meas], v[i.M1_ref], v[i.phase], v[i.phase_valid] != 0)
        v[i.status], v[i.solve_time] = int(self.control.status), self.control.mpc.solve_time
        v[i.settled] = int(self.control.settled)
