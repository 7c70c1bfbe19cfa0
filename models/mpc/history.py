"""Measured history at the controller's samples, as the window model's state needs
it: outputs and commands, raw in the model's recent window and, with memory
smoothing, low-passed before it (the repetitive controller's Q-filter). The C
controller keeps the same samples in rings and sums the kernel in the same order.
"""
from __future__ import annotations

import math

import numpy as np

from ..sysid.model import WindowModel


def binomial_kernel(m: int) -> list[float]:
    """Weights C(2m, i) / 4^m, i = 0..2m: a Gaussian-like low-pass with gain cos(pi f T)^(2m)."""
    return [math.comb(2 * m, i) / 4.0 ** m for i in range(2 * m + 1)]


class SmoothedHistory:
    """A signal's last `keep` samples, raw and centred-smoothed (binomial, half-width m):
    a sample's smoothed value is known once m newer samples are; until then it is raw."""

    def __init__(self, keep: int, m: int):
        self.keep, self.m, self.kernel = keep, m, binomial_kernel(m)
        self.raw: list[float] = []
        self.smooth: list[float] = []

    def push(self, x: float) -> None:
        self.raw.append(x)
        self.smooth.append(x)
        m = self.m
        if m and len(self.raw) >= 2 * m + 1:
            acc = 0.0
            for w, v in zip(self.kernel, self.raw[-2 * m - 1:], strict=False):   # fixed order: the C controller sums alike
                acc += w * v
            self.smooth[-m - 1] = acc
        del self.raw[:-self.keep]
        del self.smooth[:-self.keep]

    def __len__(self) -> int:
        return len(self.raw)

    def memory(self, recent: int) -> list[float]:
        """Smoothed samples, except the newest `recent` ones raw."""
        return self.smooth[:-recent] + self.raw[-recent:] if self.m else list(self.raw)


class WindowHistory:
    """Measured history at the controller's samples: the outputs y_0 .. y_k (block means
    of the fast samples since the previous controller sample) and the commands
    u_0 .. u_k, u_k being the one decided at the previous sample and applied now.

    Periodic memory: a periodic window model predicts y_{k+j} from y_{k+j-P} plus the
    response to u - u(one period earlier), i.e. the MPC is a repetitive controller.
    With smoothing m > 0, the samples older than the model's recent window, outputs
    and commands alike, are replaced by their centred binomial average over 2m+1
    samples (all in the past): the repetitive controller's Q-filter. It keeps
    last period's measurement noise from being predicted to repeat (and injected
    back); filtering the commands too makes what is not corrected decay from
    period to period instead of accumulating."""

    def __init__(self, model: WindowModel, smoothing: int = 0, keep: int | None = None):
        """keep: samples held (default: the window's, `need`)."""
        self.model = model
        self.need = model.window.first + 1
        self.keep = self.need if keep is None else keep
        self.recent = self.recent_samples(model.window)
        if smoothing > self.recent:
            raise ValueError(f"memory_smoothing {smoothing} exceeds the model's recent window of {self.recent} samples")
        self.y = SmoothedHistory(self.keep, smoothing)
        self.u = SmoothedHistory(self.keep, smoothing)

    @staticmethod
    def recent_samples(window) -> int:
        """Samples (lags 0 .. n-1, outputs and commands) that stay raw: the recent window."""
        return max(window.q, window.p + 1)

    def push_output(self, y: float, phase: float = math.nan, phase_valid: bool = True) -> None:
        """Output y of the newest sample; the task phase and its validity are for PhaseHistory
        (ignored here)."""
        self.y.push(y)

    def push_command(self, u: float) -> None:
        self.u.push(u)

    def state(self) -> np.ndarray | None:
        """x_k from y_0..y_k and u_0..u_{k-1} (None until the window is full)."""
        if len(self.y) < self.need or len(self.u) < self.need:
            return None
        return self.model.state_at(np.array(self.y.memory(self.recent)), np.array(self.u.memory(self.recent)[:-1]))

