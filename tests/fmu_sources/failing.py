"""Test FMU: works until t_fail, then logs why and raises (pythonfmu reports fmi2Fatal)."""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status


class Failing(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.t_fail, self.u, self.y = 0.5, 0.0, 0.0
        self.register_variable(Real("t_fail", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        if current_time >= self.t_fail:
            self.log("pressure sensor cable cut (test fault)", Fmi2Status.error)
            raise RuntimeError(f"simulated hardware fault at t={current_time}")
        self.y = current_time
        return True
