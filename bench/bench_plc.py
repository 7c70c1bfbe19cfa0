#!/usr/bin/env python3
"""The controller on the virtual PLC (docs/plc.md): the goals of issue 25 point 4, and the link's
round trip (point 6). Every PLC is a `cosim plc` child process on a free loopback port.

1. Lock-step: `mpc_plc` against `mpc` with ControllerC in-process at the PLC's 10 ms: the largest
   difference of the force commands (goal <= 1e-9 N), the statuses.
2. In-process references, M1 std over 12-60 s: ControllerC stepped at 10 ms, at 1 ms (as `mpc`
   ships it), and at 10 ms with the cobot's transport delay one cycle longer (the latency a
   free-running PLC adds, without the link).
3. Free-running: `mpc_plc_free` (realtime = true): M1 std and its ratio to the 10 ms figure (goal
   <= 1.5), the master's pacing, the PLC's cycle statistics.
4. The PLC killed (SIGKILL) at 20 s and started again at 22 s, lock-step and free-running: when
   F_cmd reaches 0 (goal: within 100 ms), its least value (goal >= 0), when the cobot's force
   falls below 1 N, when link_ok is back, what summary.json's warnings say; and how fast the
   cobot's own force control could bring that force below 1 N at all (its delay, bandwidth and
   rate limit: the demand dropped at once, and ramped at the bridge's safe_rate).
5. The link alone at a 10 ms cycle (--cycles PLC cycles, paced by the wall clock): lock-step,
   one exchange per cycle; free-running, the bridge's 1 ms I/O steps. Round trip p50/p99 (goal
   p99 <= 2 ms), exchanges over 2 ms and over one cycle, and the free-running PLC's overruns
   per 10,000 cycles (goal <= 1); with the CPU time the hypervisor took from the VM meanwhile
   (its "steal", the stalls no process here can prevent).

    python -m bench.bench_plc [--stop 60] [--cycles 10000] [--only 1,2,3,4,5]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from cosim.cli import exit_process
from cosim.plc.process import PlcProcess
from cosim.runner import run_scenario
from fmus.build_config import FMU_DIR, ROOT

SCENARIOS = ROOT / "cosim" / "scenarios"
CYCLE = 0.01          # s: the PLC's cycle, ControllerC's sample period
IO_STEP = 0.001       # s: the bridge's step in mpc_plc_free (the stand's I/O refresh)
T_FROM = 12.0         # s: where the metrics start (mpc.toml metrics_from)


def write(folder: Path, name: str, base: str, stop: float, body: str = "") -> Path:
    path = folder / f"{name}.toml"
    path.write_text(f'[scenario]\nbase = "{SCENARIOS / base}"\nname = "{name}"\nstop = {stop}\n{body}\n')
    return path


def controller_c(step: float, extra: str = "") -> str:
    return f'[components]\nController = {{ fmu = "{FMU_DIR / "ControllerC.fmu"}", step = {step} }}\n{extra}'


def endpoint(plc: PlcProcess) -> str:
    return f'[parameters]\n"Controller.endpoint" = "{plc.endpoint}"\n'


def steal_s() -> float:
    """s of CPU time the hypervisor has taken from this VM's vCPUs since boot (/proc/stat "steal";
    0 on a machine that reports none): the stalls no process here can prevent."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def lockstep_equality(folder: Path, stop: float) -> dict:
    _, ref = run_scenario(write(folder, "ref10", "mpc.toml", stop, controller_c(CYCLE)), None)
    with PlcProcess(mode="lockstep") as plc:
        s, r = run_scenario(write(folder, "lockstep", "mpc_plc.toml", stop, endpoint(plc)), None)
    dF = float(np.max(np.abs(r["Controller.F_cmd"] - ref["Controller.F_cmd"])))
    return {"complete": s["complete"], "max_dF_cmd_N": dF,
            "statuses_equal": bool(np.array_equal(r["Controller.status"], ref["Controller.status"])),
            "mpc_steps": int(np.count_nonzero(r["Controller.status"][::10] == 0)),
            "link_ok_min": float(r["Controller.link_ok"].min()), "M1_std_Nm": s["metrics"]["M1_std_Nm"],
            "wall_s": s["wall_time_s"]}


def mpc_cobot(name: str) -> float:
    """The Cobot's parameter `name` in `mpc`: the scenario's value, else the FMU's start value."""
    from cosim.config import load_scenario
    from fmus.cobot_fmu import Cobot
    shipped = {p.name: p.start for p in Cobot.ports}[name]
    return load_scenario("mpc").parameters.get(("Cobot", name), (shipped, None))[0]


def references(folder: Path, stop: float) -> dict:
    out = {}
    delay = mpc_cobot("delay")
    for name, step, extra in (("in-process 10 ms", CYCLE, ""), ("in-process 1 ms", 0.001, ""),
                              ("in-process 10 ms, cobot delay + 10 ms", CYCLE,
                               f'[parameters]\n"Cobot.delay" = {delay + CYCLE}\n')):
        s, _ = run_scenario(write(folder, "ref", "mpc.toml", stop, controller_c(step, extra)), None)
        out[name] = s["metrics"]["M1_std_Nm"]
    return out


def free_running(folder: Path, stop: float) -> dict:
    stolen = steal_s()
    with PlcProcess(mode="free") as plc:
        s, _ = run_scenario(write(folder, "free", "mpc_plc_free.toml", stop, endpoint(plc)), None)
    return {"complete": s["complete"], "M1_std_Nm": s["metrics"]["M1_std_Nm"], "pacing": s["realtime"],
            "plc": plc.output().strip().splitlines()[-1], "host_steal_s": steal_s() - stolen,
            "warnings": s["warnings"]}


def kill_and_restart(folder: Path, mode: str, stop: float, kill_at: float = 20.0, restart_at: float = 22.0) -> dict:
    base = "mpc_plc.toml" if mode == "lockstep" else "mpc_plc_free.toml"
    with PlcProcess(mode=mode) as plc:
        ticks = [0]

        def progress(n):
            if n is None:
                return
            ticks[0] += n
            if ticks[0] == round(kill_at * 1000):
                plc.kill()
            elif ticks[0] == round(restart_at * 1000):
                plc.start(wait=(mode == "lockstep"))    # a paced master cannot wait

        s, r = run_scenario(write(folder, f"kill_{mode}", base, stop, endpoint(plc)), None, progress=progress)
    t, F, ok, F_sup = r["time"], r["Controller.F_cmd"], r["Controller.link_ok"], r["Cobot.F_sup"]
    after = t > kill_at + 1e-9
    zero = t[after & (F == 0.0)]
    below = t[after & (F_sup < 1.0)]
    back = t[(t > restart_at) & (ok == 1)]
    return {"complete": s["complete"], "F_cmd_at_kill_N": float(F[np.searchsorted(t, kill_at - 1e-9)]),
            "F_cmd_zero_after_s": float(zero[0] - kill_at) if len(zero) else None,
            "F_cmd_min_N": float(F.min()), "F_sup_below_1N_after_s": float(below[0] - kill_at) if len(below) else None,
            "link_back_at_s": float(back[0]) if len(back) else None, "warnings": s["warnings"]}


def cobot_bound(F0: float, safe_rate: float = 2000.0, h: float = 0.001) -> dict:
    """How fast the cobot's own force control (models/cobot.py, as `mpc` sets it) can bring its
    force from F0 N, steady, below 1 N: the demand dropped to 0 at once, and ramped at safe_rate."""
    from models.cobot import ForceController
    kw = {k: mpc_cobot(k) for k in ("bandwidth", "delay", "rate_limit")}
    out = {}
    for name, rate in (("demand to 0 at once", math.inf), (f"demand ramped at {safe_rate:g} N/s", safe_rate)):
        fc = ForceController(**kw)
        for _ in range(round(1.0 / h)):
            fc.step(h, F0)
        k = 0
        while fc.step(h, max(0.0, F0 - rate * k * h)) >= 1.0:
            k += 1
        out[name] = (k + 1) * h
    return {"F0_N": F0, **kw, "F_sup_below_1N_after_s": out}


def link_round_trips(mode: str, cycles: int) -> dict:
    """The link alone, as the bridge drives it: lock-step, one exchange per 10 ms cycle, each
    waited for (PlcLink.exchange); free-running, the bridge's 1 ms I/O steps for `cycles` PLC
    cycles (PlcLink.refresh: an exchange sent when the last one is back). A round trip is an
    exchange's wall time, from the caller's sending it to the answer."""
    from fmus.plclink.client import PlcLink
    from fmus.plclink.namespace import default_mapping
    mapping = default_mapping(("M1_meas", "M1_ref", "phase"), ("F_cmd", "status"))
    period = CYCLE if mode == "lockstep" else IO_STEP
    steps = cycles if mode == "lockstep" else round(cycles * CYCLE / IO_STEP)
    stolen = steal_s()
    with PlcProcess(mode=mode) as plc:
        link = PlcLink(plc.endpoint, mapping, mode == "lockstep", timeout=1.0, connect_timeout=5.0)
        assert link.connect(), link.messages()
        trips, late, lost, last = [], 0, 0, 0.0
        w0 = time.perf_counter()
        for k in range(steps):
            due = w0 + k * period
            while (now := time.perf_counter()) < due:
                time.sleep(min(due - now, 1e-3))
            inputs = [-4.0 + 0.1 * np.sin(0.001 * k * period / IO_STEP), -4.859, (k * period / 6.0) % 1.0]
            out = link.exchange(inputs) if mode == "lockstep" else link.refresh(inputs)
            if out is None:
                lost += 1
                link.connect()
            elif link.round_trip != last or mode == "lockstep":
                trips.append(link.round_trip)
                last = link.round_trip
            late += time.perf_counter() > due + period
        link.close()
    stats = plc.output()                 # with the statistics line the PLC prints when stopped
    a = np.asarray(trips)
    return {"mode": mode, "plc_cycles": cycles, "exchanges": len(a),
            "round_trip_p50_ms": float(np.percentile(a, 50) * 1e3),
            "round_trip_p99_ms": float(np.percentile(a, 99) * 1e3), "over_2ms": int(np.sum(a > 2e-3)),
            "over_one_cycle": int(np.sum(a > CYCLE)), "driver_late_steps": int(late), "lost": lost,
            "plc": stats.strip().splitlines()[-1], "host_steal_s": steal_s() - stolen}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stop", type=float, default=60.0, help="s simulated per scenario run")
    ap.add_argument("--cycles", type=int, default=10000, help="exchanges per mode in part 5")
    ap.add_argument("--only", default="1,2,3,4,5", help="comma-separated parts to run")
    args = ap.parse_args()
    parts = {int(p) for p in args.only.split(",")}
    report: dict = {"machine": f"{os.cpu_count()} cpus, {load()} at the start"}
    with tempfile.TemporaryDirectory(prefix="bench_plc_") as tmp:
        folder = Path(tmp)
        if 1 in parts:
            report["1 lock-step equality"] = lockstep_equality(folder, args.stop)
        if 2 in parts:
            report["2 in-process M1 std (N.m)"] = references(folder, args.stop)
        if 3 in parts:
            report["3 free-running"] = free_running(folder, args.stop)
            ref = report.get("2 in-process M1 std (N.m)", {}).get("in-process 10 ms")
            if ref:
                report["3 free-running"]["ratio_to_in_process_10ms"] = report["3 free-running"]["M1_std_Nm"] / ref
        if 4 in parts:
            killed = {m: kill_and_restart(folder, m, args.stop) for m in ("lockstep", "free")}
            killed["the cobot's bound"] = cobot_bound(killed["lockstep"]["F_cmd_at_kill_N"])
            report["4 kill and restart"] = killed
        if 5 in parts:
            report["5 link at a 10 ms cycle"] = [link_round_trips(m, args.cycles) for m in ("lockstep", "free")]
    report["load"] = f"{load()} at the end"
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    exit_process(main())
