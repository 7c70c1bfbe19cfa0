"""Real-time pacing of the master: each base step starts no earlier than the wall clock allows.

Contract:
* With real-time factor `rtf`, base step n (simulated t_n = start + n h) is due at wall
  time w0 + n h / rtf, w0 the moment `start()` is called; `wait(n)` returns at or after
  that instant (a coarse sleep, then a short spin for the last SPIN_S, so that the OS's
  sleep overshoot does not become lateness).
* The schedule is anchored at w0 and never re-anchored: a late step is not made up by
  shortening waits beyond the schedule, so simulated time never drifts from wall time;
  after an overrun the following steps start without waiting until the run is on
  schedule again.
* Lateness of a step = its start minus its due time (>= 0). A step later than
  `tolerance` (default: half a base step of wall time, h / rtf / 2) is an overrun.
  `stats()` reports the overruns, the worst lateness and the lateness percentiles over
  every step (the jitter a device paced by the run would see).
* While a run is paced (start() to release()) the process is set for it: the objects that
  exist at start() are frozen out of the garbage collector (gc.freeze: a full collection
  of an interpreter holding numpy, casadi, Exudyn and asyncua walks about half a million
  objects, a stall of 0.1 s or more), and the GIL's switch interval is SWITCH_S, so that
  an FMU's own thread (the PlcBridge's link) holds up a due step by that at most, not by
  Python's default 5 ms. release() restores both (the collector: unless objects had been
  frozen before start(), by someone else); it may be called more than once.
* Without pacing the master never creates a Pacer: nothing changes.
"""
from __future__ import annotations

import gc
import sys
import time
from collections.abc import Callable

import numpy as np

SPIN_S = 3e-4   # s before a due time that the pacer stops sleeping and spins: more than the OS's sleep overshoot
SWITCH_S = 1e-4  # s, the GIL's switch interval while paced: well below the half base step an overrun is


class Pacer:
    def __init__(self, h: float, n_steps: int, rtf: float = 1.0, tolerance: float | None = None,
                 clock: Callable[[], float] = time.perf_counter, sleep: Callable[[float], None] = time.sleep):
        if not rtf > 0:
            raise ValueError(f"rtf must be > 0, got {rtf}")
        self.period = h / rtf                       # s of wall time per base step
        self.tolerance = self.period / 2 if tolerance is None else tolerance
        self.rtf, self._clock, self._sleep = rtf, clock, sleep
        self.lateness = np.zeros(n_steps, np.float32)
        self.n = 0                                  # steps waited for
        self.w0 = 0.0
        self._switch: float | None = None           # the switch interval before start(), until release()
        self._unfreeze = False                      # release() unfreezes: start() froze a process not frozen

    def start(self) -> None:
        if self._switch is None:
            self._switch = sys.getswitchinterval()
            sys.setswitchinterval(min(self._switch, SWITCH_S))
            self._unfreeze = gc.get_freeze_count() == 0
            gc.freeze()
        self.w0 = self._clock()

    def release(self) -> None:
        """The process as it was before start()."""
        if self._switch is not None:
            sys.setswitchinterval(self._switch)
            if self._unfreeze:
                gc.unfreeze()
            self._switch = None

    def wait(self, n: int) -> None:
        """Return once base step n is due; record how late it starts."""
        due = self.w0 + n * self.period
        now = self._clock()
        if now < due - SPIN_S:
            self._sleep(due - SPIN_S - now)
        while (now := self._clock()) < due:
            pass
        if n < len(self.lateness):
            self.lateness[n] = now - due
        self.n = max(self.n, n + 1)

    def stats(self) -> dict:
        late = self.lateness[:self.n].astype(float)
        if not len(late):
            return {"rtf": self.rtf, "steps": 0, "overruns": 0}
        return {"rtf": self.rtf, "steps": int(len(late)), "tolerance_s": self.tolerance,
                "overruns": int(np.count_nonzero(late > self.tolerance)),
                "worst_lateness_s": float(late.max()),
                "lateness_p50_s": float(np.percentile(late, 50)),
                "lateness_p99_s": float(np.percentile(late, 99)),
                "wall_behind_at_end_s": float(late[-1])}
