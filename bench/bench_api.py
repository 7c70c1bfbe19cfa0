#!/usr/bin/env python3
"""Cost per step of the Python API against the batch loop of `cosim run`.

On the first --seconds of `free` (the four plant FMUs, 1 ms base step), each timed
on its own fresh, initialised Simulation, the stepping only, alternated --repeat times:

1. batch: `Simulation.run()`, one call for the whole run (what `cosim run` does);
2. stepwise: `while sim.step(): pass`, one base step per Python call;
3. stepwise with a probe: as 2, plus `get("Task.M1")` and `get("Arm.phi1")` every step
   (a script reading the plant at every step).
4. software in the loop: as 2, plus every 10 ms a `get("Task.M1")` and a
   `set("Cobot.F_cmd", ...)` of a PD law (examples/software_in_the_loop.py's pattern,
   in a scenario where the cobot follows F_cmd); its own batch reference is the same
   scenario with F_cmd held (the FMUs' work differs a little: the set triggers nothing
   in the batch run).

Last, the fixed cost of one `step()` call without any FMU work (`step(0)`), as a share
of the batch loop's time per step: the bound of the API's overhead that load does not blur.

Each variant is timed by the process's CPU time (time.process_time: the FMUs run in this
process, so it is all the work of the run, and it does not count the time the other jobs
on a shared machine take the core) and by the wall clock. Prints the time per base step
(best and median of the repeats), the ratios of each stepwise variant to the batch loop
(CPU time, median to median and best to best; goal for 2: <= 1.1), and whether 2 gave
the batch run's numbers bit for bit.

    python -m bench.bench_api [--seconds 5] [--repeat 9]
"""
from __future__ import annotations

import argparse
import os
import statistics
import time
from time import process_time

from bench.common import machine
from cosim.cli import exit_process
from cosim.config import load_scenario
from cosim.simulation import Simulation


def scenario(seconds: float, follow: bool = False):
    sc = load_scenario("free")
    sc.stop = sc.start + seconds
    if follow:       # the cobot follows F_cmd (an unconnected input), as in software in the loop
        _, source = sc.parameters[("Cobot", "mode")]
        sc.parameters[("Cobot", "mode")] = (1, source)
    return sc


def batch(seconds: float, follow: bool = False):
    with Simulation(scenario(seconds, follow)) as sim:
        sim.initialize()
        c0, t0 = process_time(), time.perf_counter()
        sim.run()
        cpu, wall = process_time() - c0, time.perf_counter() - t0
        return (cpu, wall), sim.results()


def stepwise(seconds: float):
    with Simulation(scenario(seconds)) as sim:
        sim.initialize()
        step = sim.step
        c0, t0 = process_time(), time.perf_counter()
        while step():
            pass
        cpu, wall = process_time() - c0, time.perf_counter() - t0
        return (cpu, wall), sim.results()


def probed(seconds: float):
    with Simulation(scenario(seconds)) as sim:
        sim.initialize()
        step, get = sim.step, sim.get
        c0, t0 = process_time(), time.perf_counter()
        while step():
            get("Task.M1")
            get("Arm.phi1")
        cpu, wall = process_time() - c0, time.perf_counter() - t0
        return (cpu, wall), None


def in_the_loop(seconds: float):
    """A PD on the shoulder torque through the cobot force, every 10 ms."""
    with Simulation(scenario(seconds, follow=True)) as sim:
        sim.initialize()
        step, get, set_ = sim.step, sim.get, sim.set
        previous = get("Task.M1")
        c0, t0 = process_time(), time.perf_counter()
        while True:
            m1 = get("Task.M1")
            force = min(150.0, max(0.0, -5.0 * (m1 + 4.0) - 0.05 * (m1 - previous) / 0.01))
            previous = m1
            set_("Cobot.F_cmd", force)
            if not step(10):
                break
        cpu, wall = process_time() - c0, time.perf_counter() - t0
        return (cpu, wall), None


def call_overhead(calls: int = 200_000) -> float:
    """CPU seconds of one `step(0)`: the API's fixed cost per call (the wrapper, the master's
    advance with its set-up, its clock reads), without any FMU work."""
    with Simulation(scenario(0.01)) as sim:
        sim.initialize()
        step = sim.step
        c0 = process_time()
        for _ in range(calls):
            step(0)
        return (process_time() - c0) / calls


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds of `free`")
    ap.add_argument("--repeat", type=int, default=9, help="alternated repetitions of each variant")
    args = ap.parse_args(argv)
    print(f"machine: {machine()}; load average before: "
          + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    n_steps = scenario(args.seconds).n_steps
    print(f"scenario free, first {args.seconds:g} s = {n_steps} base steps of 1 ms; best and median of "
          f"{args.repeat} alternated runs, stepping only")
    variants = {"batch (Simulation.run, = cosim run)": lambda: batch(args.seconds),
                "stepwise (step() per base step)": lambda: stepwise(args.seconds),
                "stepwise + 2 get() per step": lambda: probed(args.seconds),
                "batch, cobot following F_cmd": lambda: batch(args.seconds, follow=True),
                "in the loop: get + set every 10 ms": lambda: in_the_loop(args.seconds)}
    cpus: dict[str, list[float]] = {k: [] for k in variants}
    walls: dict[str, list[float]] = {k: [] for k in variants}
    identical = True
    for _ in range(args.repeat):
        reference = None
        for name, run in variants.items():
            (cpu, wall), result = run()
            cpus[name].append(cpu)
            walls[name].append(wall)
            if name.startswith("batch (") and result is not None:
                reference = result
            elif name.startswith("stepwise (") and reference is not None and result is not None:
                identical &= result.dtype == reference.dtype and result.tobytes() == reference.tobytes()
    us = lambda x: x / n_steps * 1e6
    for name in variants:
        c, w = cpus[name], walls[name]
        print(f"  {name:38s} CPU best {us(min(c)):6.1f}, median {us(statistics.median(c)):6.1f} us/step; "
              f"wall best {us(min(w)):6.1f}, median {us(statistics.median(w)):6.1f} us/step")
    med = {k: statistics.median(v) for k, v in cpus.items()}
    best = {k: min(v) for k, v in cpus.items()}

    def ratio(a: str, b: str) -> str:
        return f"{med[a] / med[b]:.3f} (median), {best[a] / best[b]:.3f} (best)"
    b, s1 = "batch (Simulation.run, = cosim run)", "stepwise (step() per base step)"
    goal = med[s1] / med[b] <= 1.1 and best[s1] / best[b] <= 1.1
    print(f"stepwise / batch per step, CPU time: {ratio(s1, b)} (goal <= 1.1: {'met' if goal else 'NOT met'})")
    print(f"stepwise + 2 get() / batch, CPU time: {ratio('stepwise + 2 get() per step', b)}")
    print(f"in the loop / its batch (cobot following F_cmd), CPU time: "
          f"{ratio('in the loop: get + set every 10 ms', 'batch, cobot following F_cmd')}")
    print(f"stepwise results bit-identical to batch in every repeat: {identical}")
    overhead = min(call_overhead() for _ in range(3))
    print(f"fixed cost of one step() call without FMU work (step(0), best of 3 x 200000): {overhead * 1e6:.2f} us "
          f"= {overhead / (best[b] / n_steps):.3f} of the batch loop's best CPU time per step")
    print("load average after: " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    return 0 if identical else 1


if __name__ == "__main__":
    exit_process(main())
