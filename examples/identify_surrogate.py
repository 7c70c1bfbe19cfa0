"""Identification and validation of a surrogate from Python (models.sysid), then the
Controller FMU running the MPC on it.

The identification experiment (`sysid`: the task with a PRBS force perturbation and the
stand's noisy torque reading) and its validation run (`sysid_val`: another seed, +0.5 kg
at the hand) are simulated here; delay DMDc with the controllers' settings (build_fmus.py)
is fitted on one and scored on the other; the Controller of `mpc` then loads the model file.

    python examples/identify_surrogate.py [OUT]     (default results/example_sysid)
"""
import sys
from pathlib import Path

from cosim import ScenarioBuilder, Simulation
from cosim.cli import exit_process
from models.sysid import DelayDMDc, IOData, validation_figures

out = Path(sys.argv[1] if len(sys.argv) > 1 else "results/example_sysid")
out.mkdir(parents=True, exist_ok=True)
DT = 0.01                     # s, the controller's sample period


def experiment(name: str) -> IOData:
    """Support force demand -> measured shoulder torque, block means over the 10 ms samples."""
    with Simulation(name) as sim:
        sim.run()
        r = sim.results()
    return IOData(r["Cobot.F_demand"], r["Task.M1_meas"], sim.scenario.step, ["Cobot.F_demand"],
                  ["Task.M1_meas"], name).resampled(DT)


train, validation = experiment("sysid"), experiment("sysid_val")
model = DelayDMDc(q=50, period=round(6.0 / DT), rank=62).fit(train).model
fit = validation_figures(model, validation)
model_file = model.save(out / "surrogate.npz")

mpc = (ScenarioBuilder("mpc_own_surrogate", base="mpc", stop=30.0)
       .set_parameter("Controller.model_file", str(model_file.resolve())))
with Simulation(mpc) as sim:
    sim.run()
    summary = sim.save(out / "mpc", force=True)
print(f"validation fit {fit['fit_horizon']:.2f} % ({fit['horizon_s']:g} s ahead), "
      f"{fit['fit_freerun']:.2f} % (free run); model in {model_file}")
print(f"M1 std = {summary['metrics']['M1_std_Nm']:.6f} N·m from 12 s under the MPC on this surrogate")
exit_process(0)   # no interpreter finalisation after Python FMUs (README, known issue)
