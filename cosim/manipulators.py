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
        self._by_tick: dict[int, list[Event]] = defaultdict(list)
        for ev in events:
            self._by_tick[math.ceil((ev.time - start) / step - 1e-9)].append(ev)
        self.ticks = sorted(self._by_tick)
        self.applied: list[dict] = []

    def apply(self, tick: int, time: float, components: dict[str, Component]) -> None:
        for ev in self._by_tick.get(tick, ()):
            comp, var = ev.target
            components[comp].set_value(var, ev.value, time=time)
            self.applied.append({"time": time, "target": f"{comp}.{var}", "value": ev.value})
