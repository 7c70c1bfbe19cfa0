"""Drive one FMU step by step through the master's Component (fmpy underneath)."""
from __future__ import annotations

from pathlib import Path

from cosim.components import Component


class FmuHarness:
    def __init__(self, fmu: Path, inputs: list[str], outputs: list[str], parameters: dict | None = None,
                 start: float = 0.0, stop: float = 100.0, name: str = "dut"):
        self.c = Component(name, fmu)
        self.c.instantiate()
        self.c.setup_experiment(start, stop)
        for k, v in (parameters or {}).items():
            self.c.set_value(k, v)
        self.c.enter_initialization()
        self.c.exit_initialization()
        self.c.prepare_io(inputs, outputs)
        self.c.pull_outputs(start)
        self.t = start
        self.inputs, self.outputs = inputs, outputs

    def out(self) -> dict:
        vals = {}
        for block in self.c.outputs.values():
            vals.update({k: block.values[i] for k, i in block.index.items()})
        return vals

    def step(self, h: float, **u) -> dict:
        for block in self.c.inputs.values():
            for k, i in block.index.items():
                if k in u:
                    block.values[i] = u[k]
        self.c.push_inputs(self.t)
        self.c.do_step(self.t, h)
        self.t += h
        self.c.pull_outputs(self.t)
        return self.out()

    def set(self, name, value):
        self.c.set_value(name, value, time=self.t)

    def close(self):
        self.c.terminate_and_free()
