"""Signals: SIGINT, SIGTERM and SIGHUP ask a run to stop; they never interrupt an FMU call.

Contract:
* `StopFlag`: `install()` makes the three signals set it (the first signal is
  kept) instead of raising KeyboardInterrupt or killing the process; the
  master checks it at every step boundary (cosim.execution.Master.run) and
  ends the run there, with what it recorded, as interrupted.
* `deferred()`: a block in which the three signals are held back by the
  operating system and delivered when it ends, so that writing the results
  is never cut short (a second Ctrl-C while they are written does not lose
  them).
* `exit_status(signum)`: 128 + the signal's number (130, 143, 129), as a
  shell reports a process the signal ended.
"""
from __future__ import annotations

import contextlib
import signal
import threading

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class StopFlag:
    def __init__(self) -> None:
        self.signum = 0

    def __bool__(self) -> bool:
        return self.signum != 0

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum else ""

    def _handle(self, signum, frame) -> None:
        if not self.signum:
            self.signum = signum

    def install(self) -> None:
        """Route the stop signals to this flag (main thread only; elsewhere a no-op)."""
        if threading.current_thread() is threading.main_thread():
            for s in STOP_SIGNALS:
                signal.signal(s, self._handle)


@contextlib.contextmanager
def deferred():
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def exit_status(signum: int) -> int:
    return 128 + signum
