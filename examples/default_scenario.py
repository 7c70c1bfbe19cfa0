"""The default scenario (`free`: the task with the cobot playing back its support profile)
from Python, with a plot.  python examples/default_scenario.py [OUT]  (default results/example_free)"""
import sys

import matplotlib.pyplot as plt

from cosim import Simulation
from cosim.cli import exit_process

out = sys.argv[1] if len(sys.argv) > 1 else "results/example_free"
with Simulation("free") as sim:
    sim.run()
    r = sim.results()
    summary = sim.save(out, force=True)          # what `cosim run free --out OUT` writes
fig, ax = plt.subplots()
ax.plot(r["time"], r["Task.M1"])
ax.set(xlabel="time [s]", ylabel="shoulder torque M1 [N·m]", title="free")
fig.savefig(f"{out}/example_M1.png")
print(f"M1 std = {summary['metrics']['M1_std_Nm']:.6f} N·m over {len(r)} rows; plot in {out}/example_M1.png")
exit_process(0)   # no interpreter finalisation after Python FMUs (README, known issue)
