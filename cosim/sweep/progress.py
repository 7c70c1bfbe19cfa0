"""The sweep's progress on the terminal: done / running / failed of the variants to run, time left.

A tqdm bar on stderr (its rate and time left from the variants finished so far), updated
by Sweep.execute's ticks: on a terminal at most once a second, elsewhere (a log file)
only when a variant finishes; nothing when progress is off.
"""
from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, enabled: bool):
        self.bar = None
        self.tty = sys.stderr.isatty()
        self.last, self.shown = 0.0, ""
        if enabled and total:
            from tqdm import tqdm
            self.bar = tqdm(total=total, unit="variant", file=sys.stderr, dynamic_ncols=True, mininterval=1.0,
                            bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}] {postfix}")

    def tick(self, done: int, running: int, failed: int) -> None:
        if self.bar is None:
            return
        text = f"done {done - failed}, running {running}, failed {failed}"
        finished = done > self.bar.n
        if finished:
            self.bar.n = done
        if text != self.shown and (finished or (self.tty and time.monotonic() - self.last >= 1.0)):
            self.bar.set_postfix_str(text, refresh=False)
            self.bar.refresh()
            self.shown, self.last = text, time.monotonic()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
