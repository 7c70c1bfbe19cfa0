"""The repetitive MPC's periodic memory indexed by the task's phase instead of by the
sample count: what "one task period earlier" means when the task starts at any time,
pauses, or runs slower or faster than in the identification run.

A periodic window model (models/sysid/model.py, Window with period P) has the state

    [dy_k .. dy_{k-q+1}, du_{k-1} .. du_{k-p},  y_k .. y_{k-P+1},  u_{k-1} .. u_{k-P}]

with dy_j = y_j - y_{j-P}: the lag P stands for "the same point of the task one cycle
earlier", and the memory entry at lag i is the value the prediction for sample k+P-i
starts from. PhaseHistory keeps each sample's unwrapped task phase Phi (cycles) beside
its output and command, and fills the same state by phase:

    dy_{k-i} = y_{k-i} - Y(Phi_{k-i} - 1),          du_{k-i} = u_{k-i} - U(Phi_{k-i} - 1)
    memory at lag i = Y(Phi_k + (P - i) nu - 1),    U(...) likewise,

Y, U: linear interpolation over the samples' phases (`interpolate`), nu: the phase
advance per sample over the last cycle. While the task runs at the identified period
and started with the identification run's phase, Phi_k = k / P + const: every look-up
falls on a sample and the state is the sample-count one. The recent window (q outputs,
p commands) stays in time: the surrogate's dynamics are in time, not in phase.

The memory keeps HISTORY_SLACK * P samples more than the model's window, so that a
cycle up to that much longer than the model's still fits; the state exists (`state`
is not None) once the history holds one whole cycle before the recent window, of samples
whose phase was valid (`push_output`). The
C controller (fmus/controllerc/controller.c) does the same operations in the same
order.
"""
from __future__ import annotations

import math

import numpy as np

from ..sysid.model import WindowModel
from .history import WindowHistory

HISTORY_SLACK = 0.25   # the longest task cycle the memory holds, beyond the model's period, as a fraction of it
PHASE_TOL = 1e-9       # cycles by which the oldest look-up may fall before the memory (the unwrapped phase's
                       # round-off after a cycle of steps); interpolation holds the oldest value there


def memory_length(model: WindowModel) -> int:
    """Samples a phase-indexed memory keeps: the model's window and HISTORY_SLACK of a period more."""
    return model.window.first + 1 + math.ceil(HISTORY_SLACK * model.window.period)


def unwrap_phase(previous: float, last_fraction: float, fraction: float) -> float:
    """The unwrapped phase (cycles) after `previous`, whose fraction was `last_fraction`, for
    a new fraction in [0, 1): the step is taken modulo 1 in [-0.5, 0.5) and never negative,
    so the phase never runs backwards (a non-finite fraction does not advance it)."""
    if not math.isfinite(fraction):
        return previous
    step = fraction - last_fraction
    step -= math.floor(step + 0.5)
    return previous + max(step, 0.0)


def interpolate(x: np.ndarray, phase: np.ndarray, values: np.ndarray) -> np.ndarray:
    """values at phases x, linear between the samples around each x (phase non-decreasing);
    on a run of equal phases the newest sample's value; held beyond both ends."""
    n = len(phase)
    j = np.clip(np.searchsorted(phase, x, side="right"), 1, n - 1)   # phase[j-1] <= x < phase[j]
    a, b = phase[j - 1], phase[j]
    span = b - a
    w = np.where(span > 0.0, (x - a) / np.where(span > 0.0, span, 1.0), 0.0)
    w = np.minimum(np.maximum(w, 0.0), 1.0)
    v0, v1 = values[j - 1], values[j]
    return v0 + w * (v1 - v0)


class PhaseHistory(WindowHistory):
    """WindowHistory whose periodic memory is indexed by the task phase pushed with each output."""

    def __init__(self, model: WindowModel, smoothing: int = 0):
        w = model.window
        if w.period == 0:
            raise ValueError("a phase-indexed memory needs a periodic window model (identified with --period)")
        if w.ny != 1 or w.nu != 1:
            raise ValueError(f"a phase-indexed memory is for one input and one output, the model has {w.nu} and {w.ny}")
        super().__init__(model, smoothing, keep=memory_length(model))
        self.phase: list[float] = []
        self._fraction = 0.0
        self.valid = 0    # samples pushed with a valid phase since the last one without (at most keep)

    def push_output(self, y: float, phase: float = math.nan, phase_valid: bool = True) -> None:
        """Output y of the newest sample, taken at the task phase `phase` (a fraction in [0, 1)).
        A phase flagged not valid is none: it does not advance the phase, and the state is made
        only of the samples since (a memory whose phases are not the task's is no memory)."""
        if not phase_valid:
            phase, self.valid = math.nan, 0
        else:
            self.valid = min(self.valid + 1, self.keep)
        if self.phase:
            phi = unwrap_phase(self.phase[-1], self._fraction, phase)
        else:
            phi = phase if math.isfinite(phase) else 0.0
        if math.isfinite(phase):
            self._fraction = phase
        self.phase.append(phi)
        del self.phase[:-self.keep]
        self.y.push(y)

    def state(self) -> np.ndarray | None:
        """x_k (None until the history holds a whole cycle before the recent window)."""
        w, m = self.model.window, self.model
        n = min(len(self.y), len(self.u), len(self.phase), self.valid)
        if n < self.need:
            return None
        phi = np.array(self.phase[-n:])
        y = np.array(self.y.memory(self.recent)[-n:])
        u = np.array(self.u.memory(self.recent)[-n:])   # u[-1]: the command applied now, u_k
        R = max(w.q, w.p + 1)
        if phi[n - R] - 1.0 < phi[0] - PHASE_TOL:
            return None                                  # the oldest look-up's cycle is not in the memory
        # the phase advance per sample over the last cycle: samples back to Phi_k - 1, interpolated
        back = interpolate(np.array([phi[-1] - 1.0]), phi, np.arange(n, dtype=float))[0]
        nu = 1.0 / ((n - 1) - back)
        P = w.period
        lags_y, lags_u = np.arange(w.q), np.arange(1, w.p + 1)
        dy = y[n - 1 - lags_y] - interpolate(phi[n - 1 - lags_y] - 1.0, phi, y)
        du = u[n - 1 - lags_u] - interpolate(phi[n - 1 - lags_u] - 1.0, phi, u)
        ahead_y = phi[-1] + (P - np.arange(P)) * nu - 1.0
        ahead_u = phi[-1] + (P - np.arange(1, P + 1)) * nu - 1.0
        y_mem = interpolate(ahead_y, phi, y) - m.y_offset.ravel()[0]
        u_mem = interpolate(ahead_u, phi, u) - m.u_offset.ravel()[0]
        return np.concatenate([dy, du, y_mem, u_mem])
