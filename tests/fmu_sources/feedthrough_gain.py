"""Test FMU: y = k u + b with direct feedthrough, computed whenever y is read, in
Initialization Mode too (pythonfmu's own model description: y depends on u)."""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class FeedthroughGain(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.k, self.b, self.u = 2.0, 0.0, 0.0
        for name in ("k", "b"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output, getter=lambda: self.k * self.u + self.b))

    def do_step(self, current_time, step_size):
        return True
