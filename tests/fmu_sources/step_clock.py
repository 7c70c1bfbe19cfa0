"""Test FMU: reports the communication points and step sizes the master used, and
how often and with what its input was set."""
from pythonfmu import Fmi2Causality, Fmi2Slave, Integer, Real


class StepClock(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.t_step, self.h_step, self.n_steps, self.u = -1.0, 0.0, 0, 0.0
        self.n_sets, self.u_seen = 0, 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input, setter=self._set_u))
        self.register_variable(Real("t_step", causality=Fmi2Causality.output))
        self.register_variable(Real("h_step", causality=Fmi2Causality.output))
        self.register_variable(Integer("n_steps", causality=Fmi2Causality.output))
        self.register_variable(Integer("n_sets", causality=Fmi2Causality.output))
        self.register_variable(Real("u_seen", causality=Fmi2Causality.output))

    def _set_u(self, value):
        self.u = value
        self.n_sets += 1

    def do_step(self, current_time, step_size):
        self.t_step, self.h_step, self.n_steps = current_time, step_size, self.n_steps + 1
        self.u_seen = self.u
        return True
