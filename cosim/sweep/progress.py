"""The sweep's progress on the terminal: done / running / failed of the variants to run, time left.

A tqdm bar on stderr (its rate and time left from the variants finished so far), updated
by Sweep.execute's ticks; nothing when progress is off.
"""
from __future__ import annotations

import sys


class Progress:
    def __init__(self, total: int, enabled: bool):
        self.bar = None
        if enabled and total:
            from tqdm import tqdm
            self.bar = tqdm(total=total, unit="variant", file=sys.stderr, dynamic_ncols=True, mininterval=0.5,
                            bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}] {postfix}")

    def tick(self, done: int, running: int, failed: int) -> None:
        if self.bar is None:
            return
        if done > self.bar.n:
            self.bar.update(done - self.bar.n)
        self.bar.set_postfix_str(f"done {done - failed}, running {running}, failed {failed}", refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
