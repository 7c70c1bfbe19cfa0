"""Manipulators: scenario events that change inputs or tunable parameters during a run.

An event at time t acts on the first communication point at or after t,
before any component steps from there. (Fault injection belongs here too: a
manipulator sees the components between steps.)
"""
from __future__ import annotations

import math
from collections import defaultdict

from .components import Component
from .config import Event


class EventSchedule:
    def __init__(self, events: list[Event], start: float, step: float):
        self.start, self.step = start, step
        self.by_tick: dict[int, list[Event]] = defaultdict(list)   # the master's loop tests `tick in by_tick`
        self.applied: list[dict] = []
        for ev in events:
            self.add(ev)

    def tick_of(self, time: float) -> int:
        """The first tick at or after `time`."""
        return math.ceil((time - self.start) / self.step - 1e-9)

    def add(self, ev: Event) -> None:
        """Schedule one more event (after those already at its tick)."""
        tick = self.tick_of(ev.time)
        self.by_tick[tick].append(ev)

    def apply(self, tick: int, time: float, components: dict[str, Component]) -> None:
        for ev in self.by_tick.get(tick, ()):
            comp, var = ev.target
            components[comp].set_value(var, ev.value, time=time)
            self.applied.append({"time": time, "target": f"{comp}.{var}", "value": ev.value})
