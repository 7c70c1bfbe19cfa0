"""The MPC's settings, declared once: each field of MpcSettings carries its port
name, unit, description and range (`setting`). Everything else is generated from
this table: the Controller FMU's parameters and the mapping back
(fmus/controller_fmu.py), MpcSettings.check, and ControllerC's named value
references and range table (fmus/controllerc/build.py writes them into the
generated header, where a generic loop checks them).

A range is closed or open at each end, and a field may have to lie below another
one (`below`); the checks that depend on the model's sample period (the horizon in
samples, n_moves within it) are the only ones written out, in `check`. Every number
must be finite: NaN fails every comparison but one, so it is refused first.
"""
from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field, fields
from enum import IntEnum

from ..cobot import ISO_TS_15066_UPPER_ARM_QUASI_STATIC_N
from .attempts import QP_MAX_ITER, SOLVE_ATTEMPTS


class MpcStatus(IntEnum):
    OK = 0
    WARMING_UP = 1          # not yet enough history for the model's window: the warm-up feedback commands
    SOLVER_FAILED = 2       # no usable command (every solve attempt failed, or the command computed was not
                            # finite): ramping the last safe command to zero
    INPUT_NOT_FINITE = 3    # a measurement of the sample period or the reference was NaN or infinite
    INPUT_IMPLAUSIBLE = 4   # a measurement of the sample period or the reference was finite but outside
                            # [y_plausible_min, y_plausible_max] (3 wins if both)
    PHASE_INVALID = 5       # phase_source "input" and the phase input flagged not valid at the sample instant
                            # (e.g. the LiDAR's phase estimate not locked) after the MPC has had its state: the
                            # command ramps to zero, the memory's phase does not advance (3 and 4 take
                            # precedence); before, the warm-up feedback commands (status 1)
    # 3 and 4 (SampledMPC): the rejected measurements are left out of the sample period's mean and the
    # MPC goes on (on the last good sample held, if none is left); the command ramps to zero if the
    # reference was rejected or no good measurement came for more than HOLD_SAMPLES periods


MAX_MEMORY_SMOOTHING = 16   # samples: the C controller's fixed kernel buffer
MAX_HORIZON_SAMPLES = 2000  # the QP's prediction matrices are N x N: a bound on what a horizon can cost to build
HOLD_SAMPLES = 1   # sample periods in a row without a good measurement that the MPC runs on, on the last good
                   # sample held, before the command ramps to zero (SampledMPC): one glitch is bridged, an
                   # outage is not
BLOCKINGS = ("uniform", "growing")   # the move blocking's kinds, coded on the port by their index
PHASE_SOURCES = ("clock", "input")   # where the periodic memory's task phase comes from, coded likewise


@dataclass(frozen=True)
class Range:
    """lo <= value <= hi (strict where open); None: unbounded on that side."""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def holds(self, v) -> bool:
        return ((self.lo is None or (v > self.lo if self.lo_open else v >= self.lo)) and
                (self.hi is None or (v < self.hi if self.hi_open else v <= self.hi)))

    def text(self) -> str:
        if self.hi is None:
            return f"{'>' if self.lo_open else '>='} {self.lo:g}"
        if self.lo is None:
            return f"{'<' if self.hi_open else '<='} {self.hi:g}"
        return f"lie in {self.lo:g}..{self.hi:g}"


POSITIVE, NON_NEGATIVE, UNIT_INTERVAL = Range(0, lo_open=True), Range(0), Range(0, 1)
FORCE_CAP = Range(0, ISO_TS_15066_UPPER_ARM_QUASI_STATIC_N, lo_open=True)   # the cobot's own cap range


def setting(default, unit: str, description: str, *, port: str | None = None, valid: Range | None = None,
            below: str | None = None, choices: tuple[str, ...] = (), compiled: bool = False):
    """A field of MpcSettings: its FMU port (default: the field's name), SI unit and description,
    its range, the field it must lie below, the names an int port codes (choices), or
    compiled = True for a setting that is no port (fixed in the C controller's header)."""
    return field(default=default, metadata={"port": None if compiled else port, "unit": unit,
                                            "description": description, "valid": valid, "below": below,
                                            "choices": choices, "compiled": compiled})


@dataclass(frozen=True)
class SettingSpec:
    """One row of the table, as the generators read it."""
    name: str            # the MpcSettings field
    port: str | None     # the FMU port (None: compiled in)
    default: object      # the port's start value (a choice as its index)
    unit: str
    description: str
    valid: Range | None
    below: str | None    # field name
    choices: tuple[str, ...]


@dataclass
class MpcSettings:
    horizon: float = setting(0.3, "s", "prediction horizon", valid=POSITIVE)
    n_moves: int = setting(10, "", "free (blocked) command moves over the horizon")
    q_track: float = setting(1.0, "1", "weight of the torque tracking error, per (N.m)^2", valid=POSITIVE)
    # the defaults of the weights are for a noisy torque reading (`mpc_noisy`); `mpc` (a clean
    # sensor) sets r_move, r_period, settle_ratio and disturbance_gain
    r_move: float = setting(1e-3, "1", "weight of command changes, per N^2", valid=NON_NEGATIVE)
    r_period: float = setting(3e-4, "1", "weight of the correction to last task period's commands, per N^2",
                              valid=NON_NEGATIVE)
    F_cap: float = setting(150.0, "N", "largest force command (the cobot's cap); at most 150 N (ISO/TS 15066, "
                           "upper arm, quasi-static), as the cobot's", valid=FORCE_CAP)
    rate_limit: float = setting(2000.0, "N/s", "command rate limit", valid=POSITIVE)
    y_min: float = setting(-30.0, "N.m", "soft lower bound of the predicted shoulder torque", port="M1_min",
                           below="y_max")
    y_max: float = setting(30.0, "N.m", "soft upper bound of the predicted shoulder torque", port="M1_max")
    w_slack: float = setting(1e4, "", "quadratic weight of the soft bounds' violation", valid=NON_NEGATIVE,
                             compiled=True)
    w_slack_l1: float = setting(1e3, "", "linear weight of the soft bounds' violation", valid=NON_NEGATIVE,
                                compiled=True)
    soft_points: int = setting(3, "", "horizon points carrying the soft torque bounds", valid=Range(1))
    blocking: str = setting("growing", "", "move blocking: 0 uniform, 1 growing (short moves first)",
                            choices=BLOCKINGS)
    phase_source: str = setting(
        "input", "", "task phase of the periodic memory: 0 clock (sample count: the task must start at t = 0 and "
        "run at the model's period, as in the identification run), 1 the phase input (connect Task.phase; any "
        "start, period up to 1.25x the model's; unconnected, the MPC never leaves the warm-up)",
        choices=PHASE_SOURCES)
    memory_smoothing: int = setting(
        0, "", "half-width (samples) of the low-pass on last period's measurements and commands; 0 = raw",
        valid=Range(0, MAX_MEMORY_SMOOTHING))
    max_attempts: int = setting(
        len(SOLVE_ATTEMPTS), "",
        "QP solve attempts per step at most (1 = the warm start only): bounds a step's worst-case time, "
        f"at most {QP_MAX_ITER} solver iterations per attempt; if all fail, status 2",
        valid=Range(1, len(SOLVE_ATTEMPTS)))
    # integral feedback until the window is full; its crossover is the surrogate's gain times this
    warmup_gain: float = setting(
        100.0, "N/(N.m.s)", "integral gain of the feedback on M1_meas - M1_ref that commands until the MPC's "
        "window is full; 0 = F_cmd 0 until then", valid=NON_NEGATIVE)
    settle_ratio: float = setting(
        0.8, "1", "learning schedule: settle (learn slowly) once a task period's rms tracking error exceeds this "
        "fraction of the period before; back to fast learning when it doubles; 0 = always fast",
        valid=UNIT_INTERVAL)
    r_move_settled: float = setting(1e-3, "1", "r_move once settled, per N^2", valid=NON_NEGATIVE)
    r_period_settled: float = setting(3e-2, "1", "r_period once settled, per N^2", valid=NON_NEGATIVE)
    disturbance_gain: float = setting(
        0.0, "1", "gain (0..1) of the output disturbance estimate added to the predicted torque over the horizon "
        "(offset-free MPC: the low-passed one-step prediction error); 0 = none", valid=UNIT_INTERVAL)
    # the range a torque reading (and the reference) can physically take on the stand: the arm's
    # largest gravity torque at the shoulder plus the full support, and a margin; a value outside
    # it is a sensor or transmission fault, rejected as a non-finite one is (SampledMPC)
    y_plausible_min: float = setting(
        -60.0, "N.m", "lowest plausible M1_meas (and M1_ref): a value below it is a sensor fault, rejected as a "
        "NaN is (status 4); default: the arm's largest gravity torque (21 N.m) plus the full support "
        "(0.2 m x 150 N) and a margin", port="M1_plausible_min", below="y_plausible_max")
    y_plausible_max: float = setting(
        60.0, "N.m", "highest plausible M1_meas (and M1_ref): a value above it is rejected (status 4)",
        port="M1_plausible_max")

    @staticmethod
    def table() -> tuple[SettingSpec, ...]:
        """The declaration, one SettingSpec per field, in field order."""
        rows = []
        for f in fields(MpcSettings):
            m = f.metadata
            default = f.default if f.default is not MISSING else None
            if m["choices"]:
                default = m["choices"].index(default)
            rows.append(SettingSpec(f.name, None if m["compiled"] else (m["port"] or f.name), default, m["unit"],
                                    m["description"], m["valid"], m["below"], m["choices"]))
        return tuple(rows)

    @staticmethod
    def port_names() -> dict[str, str]:
        """Field name -> port name, for the settings that are ports."""
        return {s.name: s.port for s in MpcSettings.table() if s.port}

    @classmethod
    def from_ports(cls, value_of) -> MpcSettings:
        """The settings from a port's values (value_of(port name)); a choice is decoded from its index."""
        kwargs = {}
        for s in cls.table():
            if s.port is None:
                continue
            v = value_of(s.port)
            if s.choices:
                if v not in range(len(s.choices)):
                    raise ValueError(f"{s.port} = {v}: expected "
                                     f"{' or '.join(f'{i} ({c})' for i, c in enumerate(s.choices))}")
                v = s.choices[v]
            kwargs[s.name] = v
        return cls(**kwargs)

    def check(self, dt: float) -> None:
        """Raises ValueError naming the first field out of its range (dt: the model's sample period)."""
        table = self.table()
        for s in table:
            value = getattr(self, s.name)
            if isinstance(value, (int, float)) and not math.isfinite(value):
                raise ValueError(f"{s.name} must be finite, got {value}")
        n = round(self.horizon / dt) if self.horizon > 0 else 0
        for s in table:
            value = getattr(self, s.name)
            if s.valid is not None and not s.valid.holds(value):
                unit = " s" if s.name == "horizon" else ""
                raise ValueError(f"{s.name} must {'be ' if s.valid.hi is None or s.valid.lo is None else ''}"
                                 f"{s.valid.text()}{unit}, got {value}")
            if s.below is not None and not value < getattr(self, s.below):
                raise ValueError(f"{s.name} {value} must be below {s.below} {getattr(self, s.below)}")
            if s.choices and value not in s.choices:
                raise ValueError(f"{s.name} must be {' or '.join(map(repr, s.choices))}, got {value!r}")
            if s.name == "horizon":   # what depends on the sample period
                if n < 1:
                    raise ValueError(f"horizon {self.horizon} s is shorter than the model's sample period {dt} s")
                if n > MAX_HORIZON_SAMPLES:
                    raise ValueError(f"horizon {self.horizon:g} s is more than {MAX_HORIZON_SAMPLES} samples of "
                                     f"{dt:g} s")
            if s.name == "n_moves" and not 1 <= self.n_moves <= n:
                raise ValueError(f"n_moves must lie in 1..{n} (the horizon in samples), got {self.n_moves}")
