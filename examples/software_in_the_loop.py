"""Software in the loop: the plant FMUs of the test stand (Task, Muscles, Cobot, Arm) stepped
from Python, with the support controller written here: a PD on the shoulder torque M1 through
the cobot's force, computed from the stand's torque reading every 10 ms and set as
`Cobot.F_cmd`, which the cobot follows (mode 1), as a PLC's task would.

    python examples/software_in_the_loop.py [OUT]     (default results/example_sil)
"""
import sys

import numpy as np

from cosim import ScenarioBuilder, Simulation
from cosim.cli import exit_process

out = sys.argv[1] if len(sys.argv) > 1 else "results/example_sil"
T_S = 0.01                    # s, the controller's period: 10 base steps of 1 ms
M1_REF = -4.859               # N·m, the level `mpc` holds (cosim/scenarios/mpc.toml)
KP, KD = 10.0, 0.1            # N per N·m, N·s per N·m (the support's moment arm is about 0.2 m)
F_MAX = 150.0                 # N, the cobot's force cap (teststand.toml [shared] F_cap)

stand = (ScenarioBuilder("sil", system="teststand", stop=30.0, step=0.001, metrics_from=12.0)
         .set_parameters({"Cobot.mode": 1,                 # follow F_cmd
                          "Task.M1_noise_std": 0.05,       # the stand's motor-current reading, N·m
                          "Task.seed": 21}))
with Simulation(stand) as sim:
    sim.initialize()
    previous = sim.get("Task.M1_meas") - M1_REF
    while not sim.done:
        error = sim.get("Task.M1_meas") - M1_REF       # > 0: the support carries too little
        force = float(np.clip(KP * error + KD * (error - previous) / T_S, 0.0, F_MAX))
        previous = error
        sim.set("Cobot.F_cmd", force)                 # the cobot's next step takes it
        sim.step(round(T_S / sim.scenario.step))
    summary = sim.save(out, force=True)
m = summary["metrics"]
print(f"M1 std = {m['M1_std_Nm']:.6f} N·m from 12 s; "
      f"largest support force {m['F_sup_max_N']:.1f} N; results in {out}")
exit_process(0)   # no interpreter finalisation after Python FMUs (README, known issue)
