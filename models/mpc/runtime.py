"""The controller as it runs on the stand (SampledMPC), and what it is made of besides
the MPC itself: the sample clock, the learning schedule and the output disturbance
estimate. The C controller (fmus/controllerc/controller.c) mirrors these classes one
by one, with the same operations in the same order.
"""
from __future__ import annotations

import math

from ..sysid.model import WindowModel
from .history import WindowHistory
from .phase_memory import PhaseHistory
from .settings import HOLD_SAMPLES, MpcSettings, MpcStatus
from .surrogate import SurrogateMPC


class SampleClock:
    """The controller's sample instants t0 + k T, k = 0, 1, ...: `due(t)` is true once
    per instant, at the first call with t at or past it. The instants are counted,
    not summed: a running sum of T's drifts, and after enough samples fires a fast
    step early or late, which changes the block means the surrogate sees."""

    TOL = 1e-6   # fraction of T by which a caller's time may fall short of an instant (rounding)

    def __init__(self, T: float, t0: float = 0.0):
        if not T > 0:
            raise ValueError(f"sample period must be > 0, got {T}")
        self.T, self.t0, self.k = T, t0, 0   # k: index of the next instant

    def due(self, t: float) -> bool:
        if t < self.t0 + (self.k - self.TOL) * self.T:
            return False
        self.k = math.floor((t - self.t0) / self.T + self.TOL) + 1   # skips instants a long step passed
        return True


class LearningSchedule:
    """When the repetitive MPC learns fast and when slowly, from the measured tracking error.

    The error e = y - r of every sample the MPC decides (not warm-up) is summed over
    learning periods of P samples (the task period), counted from the MPC's first
    step. Fast (the settings' r_move, r_period) to begin with: a period's error is
    learnt within a few periods, but so is its sensor noise. Settled (r_move_settled,
    r_period_settled) once a period's rms error exceeds settle_ratio times the one
    before: learning no longer gains much, so it slows down and averages the noise
    over more periods (a larger period weight; r_move_settled may also lower the move
    penalty, which lowers the floor). Back to fast, with
    a new period from the next sample, as soon as the current period's squared error
    exceeds UNSETTLE^2 times a whole period's at the lowest settled rms (a reference
    step, a new task, a payload). A sample whose measurement was rejected is not
    accounted (SampledMPC).
    The C controller does the same sums in the same order."""

    UNSETTLE = 2.0   # rms error, relative to the lowest since settling, that restarts fast learning

    def __init__(self, period: int, settle_ratio: float):
        self.P, self.ratio = period, settle_ratio
        self.reset()

    def reset(self) -> None:
        self.settled = False
        self.sum, self.n = 0.0, 0
        self.last_rms = self.settled_rms = math.inf

    def update(self, e: float) -> bool:
        """Account the error of one MPC sample; True while settled."""
        if self.P == 0 or self.ratio == 0:
            return False
        self.sum += e * e
        self.n += 1
        bound = self.UNSETTLE * self.settled_rms
        if self.settled and self.sum > bound * bound * self.P:
            self.reset()
            return False
        if self.n == self.P:
            rms = math.sqrt(self.sum / self.P)
            if self.settled:
                self.settled_rms = min(self.settled_rms, rms)
            elif rms > self.ratio * self.last_rms:
                self.settled, self.settled_rms = True, rms
            self.last_rms, self.sum, self.n = rms, 0.0, 0
        return self.settled


class DisturbanceEstimate:
    """The output disturbance d the MPC adds to its predictions over the horizon
    (offset-free MPC; with gain 1 it is DMC's): the low-passed one-step prediction error
    of the surrogate, d_k = d_{k-1} + K (y_k - y_hat_{k|k-1} - d_{k-1}), y_hat_{k|k-1}
    predicted at the previous sample. The periodic window model takes a deviation from
    last period's torque to fade within its recent window, so without the estimate the
    MPC corrects what the surrogate did not predict one period later; with it, within
    the period. It also feeds sensor noise back (off by default). Without a prediction
    (warm-up, a step without a solution) d is held."""

    def __init__(self, gain: float):
        self.gain = gain
        self.reset()

    def reset(self) -> None:
        self.d = 0.0

    def update(self, y: float, y_predicted: float) -> float:
        """d after the measurement y, predicted y_predicted (NaN: none) at the previous sample."""
        if self.gain != 0.0 and math.isfinite(y_predicted):
            self.d = self.d + self.gain * ((y - y_predicted) - self.d)
        return self.d


class SampledMPC:
    """The controller as it runs on the stand: called at any fast rate, it averages the
    measured torque over each sample period, decides a command at each sample instant
    and holds it, learning fast or slowly by the LearningSchedule.

    Rejected measurements: a fast sample that is not finite, or finite but outside
    [y_plausible_min, y_plausible_max], is left out of its period's mean, so it never
    reaches the memory; if none of the period is left, the last good sample is held.
    The MPC goes on with that sample (a mean of good values is a measurement; a held one
    is used for at most HOLD_SAMPLES periods in a row, and the learning schedule and the
    disturbance estimate skip it), and `status` says that values were rejected
    (INPUT_NOT_FINITE, or INPUT_IMPLAUSIBLE if every rejected value was finite; either
    takes precedence over the MPC's own status). The command ramps to zero, with that
    status, once more than HOLD_SAMPLES periods in a row had no good value (a sensor
    outage: the MPC would be blind), or at a sample whose reference is not finite or
    outside the same range; it resumes with what it had learnt at the next good sample.
    Ramping at every rejected value instead would let one glitch change the commands
    by two ramp steps, a dip the repetitive MPC would repeat from period to period."""

    def __init__(self, model: WindowModel, settings: MpcSettings | None = None, t0: float = 0.0):
        settings = settings if settings is not None else MpcSettings()
        self.mpc = SurrogateMPC(model, settings)
        self.by_phase = settings.phase_source == "input" and model.window.period > 0   # no period: no phase
        self.history = (PhaseHistory if self.by_phase else WindowHistory)(model, settings.memory_smoothing)
        self.schedule = LearningSchedule(model.window.period, settings.settle_ratio)
        self.disturbance = DisturbanceEstimate(settings.disturbance_gain)
        self.clock = SampleClock(model.dt, t0)
        self._sum, self._count = 0.0, 0
        self._rejected = MpcStatus.OK   # why a fast sample of this period was rejected (OK: none was)
        self._last_good = 0.0           # the memory's newest sample (the last measured one, or held)
        self._held = HOLD_SAMPLES       # periods in a row without a good value (no good value yet: as many
                                        # as may be held, so that the first such period ramps)
        self._flag = MpcStatus.OK       # the rejection status of the last sample instant
        self._plausible = (settings.y_plausible_min, settings.y_plausible_max)
        self._started = False           # the MPC's state existed at a sample instant (it could run)
        self.command = 0.0

    def _segment_phase(self, t: float) -> int:
        """The phase (sample index mod P) of the newest sample, for a phase-segmented surrogate."""
        model = self.mpc.model
        return model.phase_of_cycle(self.history.phase[-1]) if self.by_phase else model.phase_at(t)

    @property
    def status(self) -> MpcStatus:
        return self._flag or self.mpc.status

    @property
    def settled(self) -> bool:
        return self.schedule.settled

    def step(self, t: float, y: float, r: float, phase: float = math.nan, phase_valid: bool = True) -> float:
        """Feed the measurement at time t (and the task phase, a fraction of the cycle, with
        phase_source "input"); returns the command to apply from t on. With phase_source
        "input", a phase flagged not valid at a sample instant is no phase: the sample enters
        the memory without advancing its phase and, once the MPC has had its state (it could
        run), the command ramps to zero (PHASE_INVALID) until the phase is valid again; the MPC
        then goes on with what it had learnt. Before that the warm-up feedback, which does not
        use the phase, commands as usual (a phase estimate that locks only after the task has
        started costs nothing then)."""
        lo, hi = self._plausible
        if not math.isfinite(y):
            self._rejected = MpcStatus.INPUT_NOT_FINITE
        elif lo <= y <= hi:
            self._sum += y
            self._count += 1
        elif not self._rejected:
            self._rejected = MpcStatus.INPUT_IMPLAUSIBLE
        if not self.clock.due(t):
            return self.command
        if self._count:
            mean, self._held = self._sum / self._count, 0
        else:
            mean, self._held = self._last_good, min(self._held + 1, HOLD_SAMPLES + 1)
        reference = (MpcStatus.INPUT_NOT_FINITE if not math.isfinite(r) else
                     MpcStatus.OK if lo <= r <= hi else MpcStatus.INPUT_IMPLAUSIBLE)
        flag = (MpcStatus.INPUT_NOT_FINITE if MpcStatus.INPUT_NOT_FINITE in (self._rejected, reference)
                else self._rejected or reference)
        self._sum, self._count, self._rejected = 0.0, 0, MpcStatus.OK
        self._last_good, self._flag = mean, flag
        phase_lost = self.by_phase and not phase_valid
        self.history.push_output(mean, phase, not phase_lost)
        x = None if reference or self._held > HOLD_SAMPLES else self.history.state()
        self._started = self._started or x is not None
        if reference or self._held > HOLD_SAMPLES:   # no reference, or no measurement for too long
            u = self.mpc.ramp_down(flag)
        elif phase_lost and self._started:           # the memory cannot be indexed: no support
            u = self.mpc.ramp_down(MpcStatus.PHASE_INVALID)
        elif x is None:
            u = self.mpc.warm_up(mean, r)
        else:
            if self._held:   # a held sample is no measurement: neither learnt from nor estimated on
                d = self.disturbance.d
            else:
                self.mpc.set_settled(self.schedule.update(mean - r))
                d = self.disturbance.update(mean, self.mpc.y_next)
            u = self.mpc.step(x, r, d, self._segment_phase(t) if self.mpc.phased else None)
        self.history.push_command(u)
        self.command = u
        return u

