#!/usr/bin/env python3
"""Master overhead and real-time factor of the plant co-simulation.

1. Master overhead: wall time of Master.run on the four FMUs of `free`, divided
   by the wall time of the bare FMI calls (set inputs, doStep, get outputs) on
   the same FMUs in a plain loop with the same schedule, making the same calls
   with the very inputs the master gave (captured in a first run: the master
   sets inputs only when they may have changed), so the FMUs do identical work.
   Goal <= 1.25.
2. Where the time goes: the bare loop again, each call timed, per component.
3. Real-time factor of `free` at its 1 ms base step, as `cosim run` reports it
   (simulated seconds per wall second of the stepping loop), each of --repeat
   runs and the best (the run least disturbed by the rest of the machine). Goal >= 20.
4. Against a second engine: `free` exported to SSP (cosim export-ssp) and run in
   OSP libcosim (libcosimpy) and in our master, both Jacobi (libcosim's algorithm)
   on the same FMUs, the stepping only, best of --repeat. Goal: ours >= 2x faster.

    python -m bench.bench_master [--seconds 10]
"""
from __future__ import annotations

import argparse
import ctypes
import time
from collections import deque
from pathlib import Path

from bench.common import machine
from cosim.cli import exit_process  # noqa: E402
from cosim.components import Component  # noqa: E402
from cosim.config import load_scenario  # noqa: E402
from cosim.execution import Master  # noqa: E402


def shortened(seconds: float):
    sc = load_scenario("free")
    sc.stop = sc.start + seconds
    return sc


def capture_inputs(seconds: float) -> dict[str, list[tuple[float, list[bytes]]]]:
    """Run the master once and keep, per component, when it was given inputs and which
    (every input block), in step order."""
    captured: dict[str, list[tuple[float, list[bytes]]]] = {}
    original = Component.push_inputs

    def spy(self, t):
        captured.setdefault(self.name, []).append((t, [bytes(b.values) for b in self.inputs.values()]))
        return original(self, t)

    Component.push_inputs = spy
    try:
        m = Master(shortened(seconds))
        m.initialize()
        captured.clear()            # keep only the stepping loop's pushes
        m.run()
        m.close()
    finally:
        Component.push_inputs = original
    return captured


def timed_master(seconds: float) -> float:
    m = Master(shortened(seconds))
    m.initialize()
    outcome, _ = m.run()
    m.close()
    assert outcome.complete
    return outcome.wall_time


def timed_bare_loop(seconds: float, captured, breakdown: dict | None = None) -> float:
    """The same FMUs, same schedule, same inputs: only the FMI calls, no master.
    With `breakdown`, each call is timed and summed per (component, call) into it
    (the timers cost a little; the returned wall time then includes them)."""
    m = Master(shortened(seconds))
    m.initialize()
    schedule = m._schedule()
    period = len(schedule)
    h = m.sc.step
    # per component: the raw calls and, for each time it was given inputs, the input bytes to load
    plans = {}
    for name, c in m.components.items():
        sets = [(fn, cc, vr, n, values) for fn, cc, vr, n, values, _ in c._setters]
        gets = [(fn, cc, vr, n, values) for fn, cc, vr, n, values, _ in c._getters]
        plans[name] = (sets, c._raw_do_step, c._c, gets, deque(captured[name]))
    due_names = [[entry[0].name for entry in due] for due in schedule]
    steps = {name: m.sc.step_multiple(name) * h for name in m.components}
    memmove, c_double = ctypes.memmove, ctypes.c_double   # the master's calls: bare ctypes functions
    clock = time.perf_counter
    t0 = clock()
    if breakdown is None:
        for n in range(m.sc.n_steps):
            t = m.sc.start + n * h
            for name in due_names[n % period]:
                sets, do_step, cc, gets, feed = plans[name]
                if feed and feed[0][0] == t:
                    for (fn, c, vr, k, values), data in zip(sets, feed.popleft()[1], strict=False):
                        memmove(values, data, len(data))
                        fn(c, vr, k, values)
                do_step(cc, c_double(t), c_double(steps[name]), 1)
                for fn, c, vr, k, values in gets:
                    fn(c, vr, k, values)
    else:
        for name in m.components:
            for call in ("set", "doStep", "get"):
                breakdown[(name, call)] = 0.0
        for n in range(m.sc.n_steps):
            t = m.sc.start + n * h
            for name in due_names[n % period]:
                sets, do_step, cc, gets, feed = plans[name]
                a = clock()
                if feed and feed[0][0] == t:
                    for (fn, c, vr, k, values), data in zip(sets, feed.popleft()[1], strict=False):
                        memmove(values, data, len(data))
                        fn(c, vr, k, values)
                b = clock()
                do_step(cc, c_double(t), c_double(steps[name]), 1)
                d = clock()
                for fn, c, vr, k, values in gets:
                    fn(c, vr, k, values)
                e = clock()
                breakdown[(name, "set")] += b - a
                breakdown[(name, "doStep")] += d - b
                breakdown[(name, "get")] += e - d
    wall = clock() - t0
    m.close()
    return wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds of `free` for the overhead")
    ap.add_argument("--repeat", type=int, default=3, help="timed repetitions (the best is reported)")
    args = ap.parse_args(argv)
    print(f"machine: {machine()}")
    print(f"scenario free, first {args.seconds:g} s, components and steps: "
          + ", ".join(f"{n} {s.step or load_scenario('free').step:g} s"
                      for n, s in load_scenario("free").components.items()))
    captured = capture_inputs(args.seconds)
    master = min(timed_master(args.seconds) for _ in range(args.repeat))
    bare = min(timed_bare_loop(args.seconds, captured) for _ in range(args.repeat))
    print(f"master loop            {master:8.3f} s wall")
    print(f"bare FMI calls loop    {bare:8.3f} s wall")
    print(f"master overhead ratio  {master / bare:8.3f}   (goal <= 1.25)")
    calls: dict = {}
    timed_bare_loop(args.seconds, captured, calls)
    print("where the time goes: microseconds of wall time per simulated millisecond (bare loop)")
    print(f"  {'component':10s} {'set':>7s} {'doStep':>7s} {'get':>7s}")
    for name in dict.fromkeys(n for n, _ in calls):
        row = [1e3 * calls[(name, k)] / args.seconds for k in ("set", "doStep", "get")]
        print(f"  {name:10s} " + " ".join(f"{x:7.2f}" for x in row))
    total = 1e3 * sum(calls.values()) / args.seconds
    print(f"  {'all':10s} {total:7.2f}  -> at most {1e3 / total:.1f} x real time for these FMUs")

    from cosim.runner import run_scenario
    rtf = []
    for _ in range(args.repeat):
        summary, _ = run_scenario("free", None)
        rtf.append(summary["real_time_factor"])
    print(f"free, full {summary['stop_time']:g} s at {summary['base_step'] * 1e3:g} ms base step, "
          f"{args.repeat} runs: real-time factor " + " ".join(f"{x:.1f}" for x in rtf)
          + f", best {max(rtf):.1f}   (goal >= 20)")
    compare_with_libcosim(args.repeat)
    exit_process(0)


def compare_with_libcosim(repeat: int) -> None:
    import tempfile

    from cosim.libcosim_engine import run_in_subprocess
    from cosim.runner import run_scenario
    from cosim.ssp import export_ssp
    with tempfile.TemporaryDirectory(prefix="bench_master_") as tmp:
        sc = load_scenario("free")
        ssp = export_ssp(sc, Path(tmp) / "free.ssp")
        scenario = Path(tmp) / "free_jacobi.toml"
        scenario.write_text(f'[scenario]\nname = "free_jacobi"\nsystem = "{ssp}"\nstop = {sc.stop}\n'
                            f'step = {sc.step}\ncoupling = "jacobi"\n')
        ours = [run_scenario(scenario, None)[0] for _ in range(repeat)]
        theirs = [run_in_subprocess(ssp, stop=sc.stop, variables=["Arm.phi1"]) for _ in range(repeat)]
    best_ours = max(s["real_time_factor"] for s in ours)
    best_theirs = max(r.real_time_factor for r in theirs)
    print(f"free from its SSP, Jacobi, {sc.stop:g} s, {repeat} runs each: real-time factor")
    print("  our master  " + " ".join(f"{s['real_time_factor']:.1f}" for s in ours) + f", best {best_ours:.1f}")
    print("  libcosim    " + " ".join(f"{r.real_time_factor:.1f}" for r in theirs) + f", best {best_theirs:.1f}")
    print(f"  ours / libcosim      {best_ours / best_theirs:8.2f}   (goal >= 2)")


if __name__ == "__main__":
    main()
