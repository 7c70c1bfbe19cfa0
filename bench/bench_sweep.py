#!/usr/bin/env python3
"""cosim sweep's scale (issue 27 point 6): 8 variants on 2 workers against the same 8 run serially.

The variants: the `mpc` scenario as shipped (60 s, the HAVOK-MPC) at 8 payloads, each writing
the usual results (results.csv, summary.json, plots). Figures:

1. serial: the 8 variant files run one after another in this process (run_scenario, as
   `cosim run` runs one), from a process that has loaded no FMU yet;
2. `cosim sweep` on a local cluster of 2 process workers, end to end (cluster start, the
   workers' first imports, the runs, the table and plots, closing): speed-up = serial / this
   (goal >= 1.8);
3. the same sweep on a cluster that is already up (--scheduler): its speed-up;
On a shared machine the wall-clock speed-up is bounded by the CPU the two workers get; the
bench prints the CPU time of each run (serial: the process's; sweep: each task's thread) and the
share of 2 cores the sweep's runs got (their CPU time / (2 x wall)).

4. the scheduler's overhead per variant: on each worker, the time from one variant's task
   ending to the next one's starting (the scheduler hearing of the end, and the next task
   reaching the worker), mean and max (goal <= 0.2 s); and the workers' idle time per variant
   in (3): (2 x wall - the tasks' wall times) / 8, which adds the load imbalance at the end.

    python -m bench.bench_sweep [--variants 8] [--workers 2] [--stop 60]

The machine is shared: the load average before and after is printed with the figures.
"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from bench.common import ROOT


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _share(rows: list[dict], wall: float, workers: int) -> str:
    cpu = sum(r["cpu_time_s"] for r in rows)
    return (f"runs' CPU {cpu:.1f} s, wall {sum(r['wall_time_s'] for r in rows):.1f} s: "
            f"{cpu / (workers * wall):.0%} of {workers} cores")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variants", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--stop", type=float, default=60.0, help="simulated s per variant (mpc: > 12)")
    args = ap.parse_args(argv)
    import dask
    from distributed import LocalCluster

    from cosim.runner import run_scenario
    from cosim.sweep import load_sweep, run_sweep
    from cosim.sweep.variants import resolve
    tmp = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    payloads = ", ".join(repr(round(0.1 * j, 3)) for j in range(args.variants))
    sweep = tmp / "bench.toml"
    sweep.write_text(f'[sweep]\nname = "bench"\nscenario = "{ROOT / "cosim" / "scenarios" / "mpc.toml"}"\n'
                     f'[grid]\nstop = [{args.stop!r}]\n"Arm.m_payload" = [{payloads}]\n')
    spec = load_sweep(sweep)
    variants = resolve(spec)
    print(f"bench_sweep: {len(variants)} variants of mpc ({args.stop:g} s each), {args.workers} workers, "
          f"{os.cpu_count()} CPUs; load average {load()}")

    files = tmp / "serial-variants"
    files.mkdir()
    t0 = time.perf_counter()
    serial_each, serial_cpu = [], []
    for v in variants:
        f = files / f"{v.id}.toml"
        f.write_text(v.text)
        t, c = time.perf_counter(), time.process_time()
        summary, result = run_scenario(f, tmp / "serial" / v.id)
        serial_each.append(time.perf_counter() - t)
        serial_cpu.append(time.process_time() - c)
        assert summary["complete"], summary["error"]
        if hasattr(result, "close"):
            result.close()
    serial = time.perf_counter() - t0
    print(f"  serial: {serial:.1f} s ({', '.join(f'{x:.1f}' for x in serial_each)}); CPU {sum(serial_cpu):.1f} s "
          f"({sum(serial_cpu) / serial:.0%} of one core); load {load()}")

    def timed_sweep(label: str, out: Path, goal: str = "", **where) -> tuple[float, list[dict]]:
        """run_sweep of the spec into `out`, timed end to end; prints its line."""
        t0 = time.perf_counter()
        rows = run_sweep(spec, out, progress=False, **where).to_pylist()
        wall = time.perf_counter() - t0
        assert all(r["status"] == "done" for r in rows), [r["error"] for r in rows]
        print(f"  cosim sweep{label}: {wall:.1f} s; speed-up {serial / wall:.2f}x{goal}; "
              f"{_share(rows, wall, args.workers)}; load {load()}")
        return wall, rows

    timed_sweep(f", local cluster of {args.workers}, end to end", tmp / "local", " (goal >= 1.8)",
                workers=args.workers)

    # configured as docs/sweep.md asks of a cluster's workers (their profiler off), as run_sweep's own
    with dask.config.set({"distributed.worker.profile.enabled": False}), \
            LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                         dashboard_address=None) as cluster:
        up, rows = timed_sweep(" on a cluster already up", tmp / "up", scheduler=cluster.scheduler_address)
    gaps = []
    by_worker: dict[str, list[dict]] = {}
    for r in rows:
        by_worker.setdefault(r["worker"], []).append(r)
    for rs in by_worker.values():
        rs.sort(key=lambda r: r["started"])
        gaps += [b["started"] - a["ended"] for a, b in zip(rs, rs[1:], strict=False)]
    idle = (args.workers * up - sum(r["wall_time_s"] for r in rows)) / len(rows)
    print(f"  scheduler overhead per variant (a task's end to the next start on its worker): "
          f"mean {1e3 * sum(gaps) / max(1, len(gaps)):.1f} ms, max {1e3 * max(gaps, default=0):.1f} ms over "
          f"{len(gaps)} hand-overs (goal <= 200 ms)")
    print(f"  workers' idle time per variant on the cluster already up: {idle:.2f} s "
          f"(tasks {', '.join(f'{w:.1f}' for w in (r['wall_time_s'] for r in rows))} s on "
          f"{', '.join(f'{len(v)}' for v in by_worker.values())} per worker)")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    from cosim.cli import exit_process
    exit_process(main())
