"""fmpy-based co-simulation master for the exoskeleton test stand.

Layout (after OSP libcosim): config (system + scenario files), builder (the
same built in code), components (one FMU), connections (slot fit, exchange
plan), execution (the master algorithm), simulation (a run stepped from
Python), observers (recording), manipulators (scenario events), runner
(results directory), metrics, plots, cli.

The Python API (docs/api.md) is what `__all__` lists; the names load on first
use, so that `cosim identify` and the other commands import no FMI code:

    from cosim import Simulation
    with Simulation("free") as sim:
        sim.initialize()
        sim.advance_to(1.0)
        print(sim.get("Arm.phi1"))
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .builder import ScenarioBuilder
    from .components import FMUError
    from .config import Scenario, ScenarioError, load_scenario
    from .execution import RunOutcome
    from .runner import run_scenario
    from .simulation import Simulation

_WHERE = {
    "Simulation": "simulation", "ScenarioBuilder": "builder", "Scenario": "config", "ScenarioError": "config",
    "load_scenario": "config", "FMUError": "components", "RunOutcome": "execution", "run_scenario": "runner",
}
__all__ = ["FMUError", "RunOutcome", "Scenario", "ScenarioBuilder", "ScenarioError", "Simulation", "load_scenario",
           "run_scenario"]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
