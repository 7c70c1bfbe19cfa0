"""Measurement noise of the stand's sensors, reproducible from a seed."""
from __future__ import annotations

import numpy as np


class GaussianNoise:
    """White Gaussian noise of standard deviation `std`; the same seed gives the same sequence.

    Samples are drawn in blocks: one numpy call per block instead of per step.
    """

    BLOCK = 4096

    def __init__(self, std: float, seed: int):
        if not std >= 0:
            raise ValueError(f"noise standard deviation must be >= 0, got {std}")
        self.std = float(std)
        self._rng = np.random.default_rng(seed)
        self._buf: list[float] = []
        self._i = 0

    def sample(self) -> float:
        if self.std == 0.0:
            return 0.0
        if self._i >= len(self._buf):
            self._buf = (self.std * self._rng.standard_normal(self.BLOCK)).tolist()
            self._i = 0
        x = self._buf[self._i]
        self._i += 1
        return x
