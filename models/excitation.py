"""Perturbation signals for identification experiments (paper, Fig. 5, open-loop branch).

PRBS: a random binary sequence, level offset +/- amplitude, switching with
probability 1/2 at every `clock` interval (its spectrum is flat up to about
0.44/clock). Multisine: Schroeder-phased sines on the frequency grid of the
`period`, between f_min and f_max, scaled so that the peak is the amplitude.
Both are functions of time only and reproducible from the seed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class PRBS:
    amplitude: float
    offset: float = 0.0
    clock: float = 0.05   # s
    seed: int = 0
    _levels: list = field(default_factory=list, init=False, repr=False)
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self):
        if not self.clock > 0:
            raise ValueError(f"PRBS clock must be > 0 s, got {self.clock}")
        self._rng = np.random.default_rng(self.seed)

    def at(self, t: float) -> float:
        k = int(math.floor(t / self.clock + 1e-9))
        while len(self._levels) <= k:   # extend the sequence on demand, same numbers for every step size
            self._levels.extend(np.where(self._rng.random(1024) < 0.5, 1.0, -1.0).tolist())
        return self.offset + self.amplitude * self._levels[k]


@dataclass
class Multisine:
    amplitude: float
    offset: float = 0.0
    f_min: float = 0.1    # Hz
    f_max: float = 5.0    # Hz
    period: float = 20.0  # s, the frequency grid is k / period
    seed: int = 0

    def __post_init__(self):
        k = np.arange(max(1, math.ceil(self.f_min * self.period)), math.floor(self.f_max * self.period) + 1)
        if len(k) == 0:
            raise ValueError(f"no frequency of the grid 1/{self.period} Hz lies in [{self.f_min}, {self.f_max}] Hz")
        n = len(k)
        rng = np.random.default_rng(self.seed)
        # Schroeder phases (low crest factor), randomly shifted by the seed
        self._w = 2 * np.pi * k / self.period
        self._phi = -np.pi * np.arange(n) * (np.arange(n) + 1) / n + rng.uniform(0, 2 * np.pi)
        t = np.linspace(0, self.period, 20 * int(self.f_max * self.period) + 1)
        peak = np.max(np.abs(np.cos(np.outer(t, self._w) + self._phi).sum(axis=1)))
        self._scale = self.amplitude / peak

    def at(self, t: float) -> float:
        return self.offset + self._scale * float(np.cos(self._w * t + self._phi).sum())
