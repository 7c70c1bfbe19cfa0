"""Test FMU: x' = -a x + b u, y = x, integrated exactly for a held input.

A plain pythonfmu slave (no units, pythonfmu's own model description): it
stands for "any FMI 2.0 co-simulation FMU" in the master tests. Exact
integration leaves the coupling as the only source of error.
"""
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class LinearFirstOrder(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.a, self.b, self.x0, self.u, self.y = 1.0, 1.0, 0.0, 0.0, 0.0
        for name in ("a", "b", "x0"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        self.y = self.x0

    def do_step(self, current_time, step_size):
        e = math.exp(-self.a * step_size)
        self.y = e * self.y + (1.0 - e) / self.a * self.b * self.u
        return True
