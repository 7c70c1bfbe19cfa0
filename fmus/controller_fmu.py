"""Controller FMU: HAVOK-MPC of the shoulder torque through the cobot's force (models.mpc).

The master may step it faster than its sample period (e.g. at the arm's 1 ms):
it averages M1_meas over each sample period, as the surrogate was identified
from block means, decides a command at every sample instant and holds F_cmd.

F_cmd is finite and in [0, F_cap], within rate_limit of the last command, by
construction (models/mpc.py): a Real parameter that is not finite, or out of its
range, and a model file with NaN or infinite arrays are refused at
initialisation (an FMU error naming the parameter or model_file); M1_meas values
that are not finite or outside [M1_plausible_min, M1_plausible_max] never enter
the MPC's memory (status 3, 4).
"""
import math
import re
from pathlib import Path

from fmus.fmu_base import PortSlave, input_port, output, parameter
from models.mpc import QP_MAX_ITER, MpcSettings, SampledMPC
from models.sysid import load_model

S = MpcSettings
BLOCKINGS = ("uniform", "growing")
BUNDLED_MODEL = "mpc_model.npz"   # placed in resources/ by build_fmus.py
# the MpcSettings fields whose port has another name (settings_from)
SETTING_PORTS = {"y_min": "M1_min", "y_max": "M1_max", "y_plausible_min": "M1_plausible_min",
                 "y_plausible_max": "M1_plausible_max"}

PORTS = (
    parameter("model_file", "", "", "surrogate model (.npz from cosim identify); empty = the bundled one"),
    parameter("sample_period", 0.01, "s", "controller sample period; must equal the model's sample period"),
    parameter("horizon", S.horizon, "s", "prediction horizon"),
    parameter("n_moves", S.n_moves, "", "free (blocked) command moves over the horizon"),
    parameter("q_track", S.q_track, "1", "weight of the torque tracking error, per (N.m)^2"),
    parameter("r_move", S.r_move, "1", "weight of command changes, per N^2"),
    parameter("r_period", S.r_period, "1", "weight of the correction to last task period's commands, per N^2"),
    parameter("F_cap", S.F_cap, "N", "largest force command (the cobot's cap)"),
    parameter("rate_limit", S.rate_limit, "N/s", "command rate limit"),
    parameter("M1_min", S.y_min, "N.m", "soft lower bound of the predicted shoulder torque"),
    parameter("M1_max", S.y_max, "N.m", "soft upper bound of the predicted shoulder torque"),
    parameter("soft_points", S.soft_points, "", "horizon points carrying the soft torque bounds"),
    parameter("blocking", BLOCKINGS.index(S.blocking), "", "move blocking: 0 uniform, 1 growing (short moves first)"),
    parameter("memory_smoothing", S.memory_smoothing, "",
              "half-width (samples) of the low-pass on last period's measurements and commands; 0 = raw"),
    parameter("max_attempts", S.max_attempts, "",
              "QP solve attempts per step at most (1 = the warm start only): bounds a step's worst-case time, "
              f"at most {QP_MAX_ITER} solver iterations per attempt; if all fail, status 2"),
    parameter("warmup_gain", S.warmup_gain, "N/(N.m.s)",
              "integral gain of the feedback on M1_meas - M1_ref that commands until the MPC's window is full; "
              "0 = F_cmd 0 until then"),
    parameter("settle_ratio", S.settle_ratio, "1",
              "learning schedule: settle (learn slowly) once a task period's rms tracking error exceeds this "
              "fraction of the period before; back to fast learning when it doubles; 0 = always fast"),
    parameter("r_move_settled", S.r_move_settled, "1", "r_move once settled, per N^2"),
    parameter("r_period_settled", S.r_period_settled, "1", "r_period once settled, per N^2"),
    parameter("disturbance_gain", S.disturbance_gain, "1",
              "gain (0..1) of the output disturbance estimate added to the predicted torque over the horizon "
              "(offset-free MPC: the low-passed one-step prediction error); 0 = none"),
    parameter("M1_plausible_min", S.y_plausible_min, "N.m",
              "lowest plausible M1_meas (and M1_ref): a value below it is a sensor fault, rejected as a NaN is "
              "(status 4); default: the arm's largest gravity torque (21 N.m) plus the full support (0.2 m x 150 N) "
              "and a margin"),
    parameter("M1_plausible_max", S.y_plausible_max, "N.m",
              "highest plausible M1_meas (and M1_ref): a value above it is rejected (status 4)"),
    input_port("M1_meas", 0.0, "N.m", "measured shoulder torque"),
    input_port("M1_ref", -3.0, "N.m", "shoulder torque reference (constant)"),
    output("F_cmd", "N", "support force command for the cobot, in [0, F_cap]"),
    output("status", "", "0 ok, 1 warming up (window not yet full: the warm-up feedback commands), "
                         "2 no usable command (every QP solve attempt failed, or the command was not finite): the "
                         "command ramps to zero; 3 a value of M1_meas in this sample period, or M1_ref, was not "
                         "finite, 4 the same outside [M1_plausible_min, M1_plausible_max] (3 wins; 3 and 4 take "
                         "precedence over 0-2): the rejected M1_meas values are left out of the MPC's memory (the "
                         "last good sample is held if none is left) and the MPC goes on; the command ramps to zero "
                         "while M1_ref is rejected and after more than one sample period in a row without a good "
                         "M1_meas", start=1),
    output("solve_time", "s", "wall time of the last MPC step's QP solves (all attempts)"),
    output("settled", "", "1 while the MPC learns at the settled weights (slowly), 0 while fast", start=0),
)


def settings_from(values, idx) -> MpcSettings:
    v, i = values, idx
    return MpcSettings(horizon=v[i.horizon], n_moves=v[i.n_moves], q_track=v[i.q_track], r_move=v[i.r_move],
                       r_period=v[i.r_period], F_cap=v[i.F_cap], rate_limit=v[i.rate_limit], y_min=v[i.M1_min],
                       y_max=v[i.M1_max], soft_points=v[i.soft_points], blocking=blocking_name(v[i.blocking]),
                       memory_smoothing=v[i.memory_smoothing], max_attempts=v[i.max_attempts],
                       warmup_gain=v[i.warmup_gain], settle_ratio=v[i.settle_ratio],
                       r_move_settled=v[i.r_move_settled], r_period_settled=v[i.r_period_settled],
                       disturbance_gain=v[i.disturbance_gain], y_plausible_min=v[i.M1_plausible_min],
                       y_plausible_max=v[i.M1_plausible_max])


def blocking_name(code: int) -> str:
    if code not in range(len(BLOCKINGS)):
        raise ValueError(f"blocking = {code}: expected 0 (uniform) or 1 (growing)")
    return BLOCKINGS[code]


class Controller(PortSlave):
    description = ("HAVOK-MPC: linear MPC on the identified HAVOKc surrogate (state = window of measurements, "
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
            raise ValueError(re.sub(r"\b(y_min|y_max|y_plausible_min|y_plausible_max)\b",
                                    lambda m: SETTING_PORTS[m.group(1)], str(e))) from None
        v[i.status] = int(self.control.status)

    def step(self, t, dt):
        v, i = self.values, self.idx
        v[i.F_cmd] = self.control.step(t, v[i.M1_meas], v[i.M1_ref])
        v[i.status], v[i.solve_time] = int(self.control.status), self.control.mpc.solve_time
        v[i.settled] = int(self.control.settled)
