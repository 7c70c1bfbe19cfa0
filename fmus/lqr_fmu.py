"""Lqr FMU: discrete LQR holding the arm at the lower task pose (models.lqr), for Fig. 7."""
from fmus.fmu_base import PortSlave, input_port, output, parameter
from models.arm_parameters import ArmParameters
from models.lqr import M1_OP, M2_OP, LqrController, design_lqr


class Lqr(PortSlave):
    description = ("Discrete LQR on the deviations of M1 and M2 about the static pose held by "
                   "M1 = -1.2 N*m, M2 = 2.3 N*m (paper, Sect. 8); disabled it holds those torques")
    default_step = 0.01
    ports = (
        parameter("enabled", True, "", "true: LQR feedback; false: constant operating torques (free arm)",
                  tunable=True),
        parameter("sample_period", 0.01, "s", "controller sample period the LQR is designed for"),
        parameter("dphi_max", 0.01, "rad", "Bryson weight: acceptable angle deviation"),
        parameter("rate_max", 0.2, "rad/s", "Bryson weight: acceptable rate deviation"),
        parameter("dM_max", 2.0, "N.m", "Bryson weight: acceptable torque deviation"),
        parameter("M_limit", 20.0, "N.m", "saturation of both torque commands"),
        parameter("M1_op", M1_OP, "N.m", "operating shoulder torque"),
        parameter("M2_op", M2_OP, "N.m", "operating elbow torque"),
        input_port("phi1", 0.0, "rad", "measured upper-arm angle"),
        input_port("phi2", 0.0, "rad", "measured forearm angle"),
        input_port("dphi1", 0.0, "rad/s", "measured upper-arm rate"),
        input_port("dphi2", 0.0, "rad/s", "measured forearm rate"),
        output("M1", "N.m", "shoulder torque command"),
        output("M2", "N.m", "elbow torque command"),
        output("phi1_op", "rad", "operating-point upper-arm angle"),
        output("phi2_op", "rad", "operating-point forearm angle"),
        output("spectral_radius", "1", "largest closed-loop eigenvalue magnitude of the design (< 1: stable)"),
    )
    initial_inputs = ("phi1", "phi2", "dphi1", "dphi2")

    def setup(self):
        v, i = self.values, self.idx
        design = design_lqr(ArmParameters(), v[i.sample_period], v[i.dphi_max], v[i.rate_max], v[i.dM_max],
                            (v[i.M1_op], v[i.M2_op]))
        self.control = LqrController(design, bool(v[i.enabled]), v[i.M_limit])
        v[i.phi1_op], v[i.phi2_op] = design.x_op[0], design.x_op[1]
        v[i.spectral_radius] = float(max(abs(design.closed_loop_eigenvalues)))
        self._in = (i.phi1, i.phi2, i.dphi1, i.dphi2)
        self._sample_period = v[i.sample_period]   # fixed parameter
        self._warned = False

    def initial_outputs(self):
        self._step_outputs()

    def _step_outputs(self):
        v = self.values
        v[self.idx.M1], v[self.idx.M2] = self.control.step(*[v[k] for k in self._in])

    def on_tunable_change(self, names):
        self.control.enabled = bool(self.value("enabled"))

    def step(self, t, dt):
        if not self._warned and abs(dt - self._sample_period) > 1e-9:
            self.log(f"{self.instance_name}: stepped with {dt} s but designed for sample_period "
                     f"{self._sample_period} s")
            self._warned = True
        self._step_outputs()
