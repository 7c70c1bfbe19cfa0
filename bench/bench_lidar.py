#!/usr/bin/env python3
"""LiDAR rig accuracy and speed over the whole task trajectory (paper, Sect. 7).

The true arm motion comes from the `free` scenario (two task cycles, 12 s). The
rig watches it at 30 Hz, each sensor at its own trigger time, range noise
sigma = 5 mm, default resolution 160 x 120 per sensor. For 8 sensors, 4
sensors, and 8 with one dead: RMS error of phi1 and phi2 (against the true
angles at each estimate's reference time), RMS hand-position error, and time
per frame for the extraction alone and for rendering plus extraction, on one
core. Writes results/lidar_report/{report.md, summary.json, merged_frame.png,
angles.png}.

In the loop (issue 26), through the shipped scenarios run in-process: what a reader
of the Lidar's outputs sees at every 1 ms step of `lidar` (8 sensors, 4, 8 with one
dead), the held frame estimate and the pose predicted to now against the true
angles, the hand, the phase estimate against Task.phase (also with the task
started late and run 10 % slower and faster than the estimator's nominal 6 s);
`exo` (the controller's phase from the LiDAR) against `exo_taskphase` (the same run,
phase from Task.phase): M1 std over 12-60 s, with two sensors and with all sensors
dead from 20 s, and each run's real-time factor; the rig's time per frame split into
ray casting, registration (merge, background removal) and fitting. Writes
loop.md, loop.json and loop_angles.png there too.

    python -m bench.bench_lidar [--out results/lidar_report] [--skip-frames] [--skip-exo]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

# one core, as the goals are stated: pin the process and keep Open3D/numpy single-threaded
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})

import numpy as np  # noqa: E402

from bench.common import ROOT  # noqa: E402
from bench.common import run as run_file  # noqa: E402
from cosim.cli import exit_process  # noqa: E402
from cosim.lidar_plots import draw_frame  # noqa: E402
from models import kinematics as kin  # noqa: E402
from models.lidar.extraction import merge  # noqa: E402
from models.lidar.pipeline import LidarPipeline, SimulatedRig  # noqa: E402
from models.lidar.rig import ArmGeometry, Rig, layout  # noqa: E402


def true_trajectory(seconds: float = 12.0):
    from cosim.config import load_scenario
    from cosim.execution import Master
    sc = load_scenario("free")
    sc.stop = seconds
    sc.record = ["Arm.phi1", "Arm.phi2"]
    m = Master(sc)
    m.initialize()
    out, rec = m.run()
    m.close()
    r = rec.result()
    return r["time"], r["Arm.phi1"], r["Arm.phi2"]


def run(config: str, t, phi1, phi2, n_sensors: int, dead=(), width=160, height=120, sigma=0.005, seed=11):
    rig = Rig(layout(n_sensors, width, height), ArmGeometry(), noise_sigma=sigma, seed=seed, dead_sensors=dead)
    pipe = LidarPipeline(SimulatedRig(rig), {"geometry": rig.geo})
    source, ex = pipe.source, pipe.extractor
    est, render_t, extract_t, sample, split = [], [], [], None, []
    acc = 0.0
    for k in range(len(t)):
        t0 = time.perf_counter()
        shots = source.advance(t[k], phi1[k], phi2[k])
        acc += time.perf_counter() - t0
        if shots is None:
            continue
        t0 = time.perf_counter()
        cloud = merge(shots, ex.calibration)   # the registration, timed alone (process repeats it)
        t1 = time.perf_counter()
        ex.arm_points(cloud)
        t2 = time.perf_counter()
        e = ex.process(shots)                  # refers to the frame's mean shot time
        t3 = time.perf_counter()
        extract_t.append(t3 - t2)
        split.append((t1 - t0, t2 - t1))
        render_t.append(acc)
        acc = 0.0
        est.append(e)
        if sample is None and t[k] > 2.0:      # a frame while lifting, for the picture
            sample = (shots, e, rig)
    est = est[3:]                              # the first frames start from no estimate
    tr = np.array([e.t_ref for e in est])
    valid = np.array([e.valid for e in est])
    p1t, p2t = np.interp(tr, t, phi1), np.interp(tr, t, phi2)
    e1 = np.degrees(np.array([e.phi1 for e in est]) - p1t)
    e2 = np.degrees(np.array([e.phi2 for e in est]) - p2t)
    g = rig.geo
    hand_t = np.array([kin.forward(a, b, g.l1, g.l2)[2:] for a, b in zip(p1t, p2t, strict=False)])
    hand_e = np.array([e.points(g)[2:] for e in est])
    render_t, extract_t = np.array(render_t[3:]), np.array(extract_t[3:])
    merge_t, segment_t = (np.array(c[3:]) for c in zip(*split, strict=False))
    fit_t = np.maximum(extract_t - merge_t - segment_t, 0.0)
    return {"config": config, "frames": len(est), "valid_fraction": float(valid.mean()),
            "rms_phi1_deg": float(np.sqrt(np.mean(e1 ** 2))), "rms_phi2_deg": float(np.sqrt(np.mean(e2 ** 2))),
            "max_phi_deg": float(max(np.abs(e1).max(), np.abs(e2).max())),
            "rms_hand_mm": float(1e3 * np.sqrt(np.mean(np.sum((hand_e - hand_t) ** 2, axis=1)))),
            "extraction_ms_median": float(1e3 * np.median(extract_t)), "extraction_ms_p95": float(1e3 * np.percentile(extract_t, 95)),
            "render_plus_extraction_ms_median": float(1e3 * np.median(render_t + extract_t)),
            "render_plus_extraction_ms_p95": float(1e3 * np.percentile(render_t + extract_t, 95)),
            "profile_ms_median": {"ray casting (8 shots)" if n_sensors == 8 else "ray casting": float(1e3 * np.median(render_t)),
                                  "registration (merge)": float(1e3 * np.median(merge_t)),
                                  "background removal": float(1e3 * np.median(segment_t)),
                                  "chain fit": float(1e3 * np.median(fit_t))},
            "_series": (tr, p1t, p2t, np.array([e.phi1 for e in est]), np.array([e.phi2 for e in est])),
            "_sample": sample}


def picture(path: Path, sample) -> None:
    shots, e, rig = sample
    draw_frame(path, shots, e, rig.sensors, rig.geo, "merged frame, coloured by sensor")


def angles_plot(path: Path, results) -> None:
    from cosim.plots import plt, save_figure
    fig, axes = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    tr, p1t, p2t, _, _ = results[0]["_series"]
    axes[0].plot(tr, np.degrees(p1t), "k", lw=1.5, label="true phi1")
    axes[0].plot(tr, np.degrees(p2t), "0.5", lw=1.5, label="true phi2")
    for r in results:
        tr, p1t, p2t, e1, e2 = r["_series"]
        axes[0].plot(tr, np.degrees(e1), ".", ms=2, label=f"phi1 est, {r['config']}")
        axes[1].plot(tr, np.degrees(e1 - p1t), lw=0.8, label=f"phi1 error, {r['config']}")
        axes[1].plot(tr, np.degrees(e2 - p2t), lw=0.8, ls="--", label=f"phi2 error, {r['config']}")
    axes[0].set(ylabel="angle (deg)", title="LiDAR estimates vs true angles")
    axes[1].set(xlabel="time (s)", ylabel="error (deg)")
    for a in axes:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, ncol=3)
    save_figure(fig, path)


# -- in the loop (issue 26) ------------------------------------------------------------------------
LIDAR_COLUMNS = ["Arm.phi1", "Arm.phi2", "Task.phase", "Lidar.phi1_est", "Lidar.phi2_est", "Lidar.phi1_pred",
                 "Lidar.phi2_pred", "Lidar.phi1_pred_std", "Lidar.phi2_pred_std", "Lidar.phase", "Lidar.phase_status",
                 "Lidar.phase_valid", "Lidar.period_est", "Lidar.latency", "Lidar.valid", "Lidar.pred_valid"]
EXO_COLUMNS = LIDAR_COLUMNS + ["Task.M1", "Task.M1_meas", "Controller.F_cmd", "Controller.status", "Cobot.F_sup"]
FAIL_AT = 20.0   # s: sensors fail here in the exo runs with failures


def scenario_file(out: Path, name: str, base: str, parameters: dict | None = None, shared: dict | None = None,
                  events: dict | None = None, record=LIDAR_COLUMNS, stop: float | None = None) -> Path:
    """A scenario that is the shipped `base` with these changes (written next to the report)."""
    lines = ["[scenario]", f'base = "{ROOT / "cosim" / "scenarios" / (base + ".toml")}"', f'name = "{name}"',
             f"record = {json.dumps(record)}"] + ([f"stop = {stop!r}"] if stop else [])
    for table, entries in (("parameters", parameters), ("shared", shared)):
        if entries:
            lines += [f"[{table}]"] + [f"{json.dumps(k)} = {json.dumps(v)}" for k, v in entries.items()]
    if events:
        lines += ["[[events]]", f"time = {FAIL_AT!r}",
                  "set = { " + ", ".join(f"{json.dumps(k)} = {json.dumps(v)}" for k, v in events.items()) + " }"]
    path = out / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def wrapped(a, b):
    return (np.asarray(a) - np.asarray(b) + 0.5) % 1.0 - 0.5


def loop_figures(summary, r, period: float = 6.0, t_start: float = 0.0) -> dict:
    """What a reader of the Lidar's outputs sees at every step, against the truth of the same step."""
    t = r["time"]
    first = t[np.argmax(r["Lidar.valid"] > 0)] if np.any(r["Lidar.valid"] > 0) else t[-1]
    m = t >= first + 0.2                                       # after the filter's first 0.2 s
    g = ArmGeometry()

    def hand(a, b):
        return np.c_[g.l1 * np.sin(a) + g.l2 * np.sin(b), -g.l1 * np.cos(a) - g.l2 * np.cos(b)]
    out = {"rtf": summary["real_time_factor"]}
    true_hand = hand(r["Arm.phi1"][m], r["Arm.phi2"][m])
    moving = np.abs(np.gradient(r["Arm.phi1"], t))[m] > 0.1
    for tag, c1, c2 in (("held", "Lidar.phi1_est", "Lidar.phi2_est"), ("pred", "Lidar.phi1_pred", "Lidar.phi2_pred")):
        e1, e2 = (np.degrees(r[c][m] - r[a][m]) for c, a in ((c1, "Arm.phi1"), (c2, "Arm.phi2")))
        eh = 1e3 * np.linalg.norm(hand(r[c1][m], r[c2][m]) - true_hand, axis=1)
        out[tag] = {"rms_phi1_deg": float(np.sqrt(np.mean(e1 ** 2))), "rms_phi2_deg": float(np.sqrt(np.mean(e2 ** 2))),
                    "max_phi1_deg": float(np.abs(e1).max()), "max_phi2_deg": float(np.abs(e2).max()),
                    "rms_hand_mm": float(np.sqrt(np.mean(eh ** 2))), "max_hand_mm": float(eh.max()),
                    "rms_phi_moving_deg": float(np.sqrt(np.mean(np.r_[e1[moving], e2[moving]] ** 2)))}
    out["pred"]["mean_std_deg"] = float(np.degrees(np.mean(np.r_[r["Lidar.phi1_pred_std"][m],
                                                                  r["Lidar.phi2_pred_std"][m]])))
    pub = r["Lidar.latency"][m]
    out["latency_ms"] = [float(1e3 * pub.min()), float(1e3 * pub.max())]
    locked = r["Lidar.phase_status"] == 1
    if locked.any():
        t_lock = float(t[np.argmax(locked)])
        task = t >= t_start + period / 6                        # from the first lift on
        ep = 1e3 * period * wrapped(r["Lidar.phase"], r["Task.phase"])
        out["phase"] = {"locked_at_s": t_lock, "lock_after_lift_start_s": t_lock - (t_start + period / 6),
                        "rms_ms_from_lock": float(np.sqrt(np.mean(ep[t >= t_lock] ** 2))),
                        "max_ms_from_lock": float(np.abs(ep[t >= t_lock]).max()),
                        "rms_ms_from_first_lift": float(np.sqrt(np.mean(ep[task] ** 2))),
                        "period_est_s": float(r["Lidar.period_est"][-1])}
    return out


def loop_runs(out: Path) -> dict:
    res = {}
    for name, params, shared in (("8 sensors", {}, None), ("4 sensors", {"Lidar.layout": 4}, None),
                                 ("8 sensors, one dead", {"Lidar.dead_sensor": 2}, None),
                                 ("8, task 1.7 s late", {"Task.t_start": 1.7}, None),
                                 ("8, period 6.6 s (+10 %)", {}, {"task_period": 6.6}),
                                 ("8, period 5.4 s (-10 %)", {}, {"task_period": 5.4})):
        tag = "lidar_" + "".join(c if c.isalnum() else "_" for c in name)
        period = (shared or {}).get("task_period", 6.0)
        stop = 12.0 if period <= 6.0 and not params.get("Task.t_start") else 15.0
        summary, r = run_file(scenario_file(out, tag, "lidar", params, shared, stop=stop))
        res[name] = loop_figures(summary, r, period, params.get("Task.t_start", 0.0))
        if name == "8 sensors":
            res["_series"] = r
        print(name, json.dumps(res[name]), flush=True)
    return res


def exo_runs(out: Path) -> dict:
    res = {}
    for name, base, events in (("exo", "exo", None), ("exo_taskphase", "exo_taskphase", None),
                               ("exo, sensors 2 and 5 dead from 20 s", "exo", {"Lidar.failed_sensors": 36}),
                               ("exo, all sensors dead from 20 s", "exo", {"Lidar.failed_sensors": 255})):
        tag = "".join(c if c.isalnum() else "_" for c in name)
        summary, r = run_file(scenario_file(out, tag, base, events=events, record=EXO_COLUMNS))
        f = loop_figures(summary, r, 6.0, 0.5)
        f["M1_std_Nm"] = summary["metrics"]["M1_std_Nm"]
        t, F, st = r["time"], r["Controller.F_cmd"], r["Controller.status"]
        after = t >= FAIL_AT
        if events:
            f["M1_std_from_20s_Nm"] = float(np.std(r["Task.M1"][after]))
            f["M1_std_12_20s_Nm"] = float(np.std(r["Task.M1"][(t >= 12.0) & (t < FAIL_AT)]))
            lost = after & (r["Lidar.phase_valid"] == 0)
            f["phase_valid_dropped_at_s"] = float(t[np.argmax(lost)]) if lost.any() else None
            zero = after & (F == 0.0) & (np.cumsum(F[::-1] > 0)[::-1] == 0)   # zero from here to the end
            f["F_cmd_zero_from_s"] = float(t[np.argmax(zero)]) if zero.any() else None
            f["status_5_fraction_after"] = float(np.mean(st[after] == 5))
            f["F_cmd_at_fail_N"] = float(np.interp(FAIL_AT, t, F))
        res[name] = f
        if name == "exo":
            res["_series"] = r
        print(name, json.dumps(f), flush=True)
    ref = res["exo_taskphase"]["M1_std_Nm"]
    res["ratio"] = {k: res[k]["M1_std_Nm"] / ref for k in res if not k.startswith("_") and "M1_std_Nm" in res[k]}
    return res


def loop_plot(path: Path, r) -> None:
    from cosim.plots import plt, save_figure
    t = r["time"]
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    for j in (1, 2):
        axes[0].plot(t, np.degrees(r[f"Lidar.phi{j}_est"] - r[f"Arm.phi{j}"]), lw=0.6, label=f"phi{j} held - true")
        axes[0].plot(t, np.degrees(r[f"Lidar.phi{j}_pred"] - r[f"Arm.phi{j}"]), lw=0.8, label=f"phi{j} predicted - true")
    axes[0].set(ylabel="error (deg)", ylim=(-10, 10), title="what the Lidar's outputs say at every 1 ms step")
    axes[1].plot(t, 6e3 * wrapped(r["Lidar.phase"], r["Task.phase"]), lw=0.8, label="phase error (ms)")
    axes[1].set(ylabel="phase error (ms)", ylim=(-60, 60))
    axes[2].plot(t, r["Task.phase"], "k", lw=1.0, label="Task.phase")
    axes[2].plot(t, r["Lidar.phase"], "--", lw=1.0, label="Lidar.phase")
    axes[2].set(xlabel="time (s)", ylabel="phase")
    for a in axes:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, ncol=4)
    save_figure(fig, path)


def loop_report(loop: dict, exo: dict | None) -> str:
    rows = ["| run | RMS phi1 / phi2 (deg) | max phi1 / phi2 (deg) | RMS hand (mm) | RMS while moving (deg) | "
            "phase RMS from lock (ms) | lock after lift start (s) | RTF |", "|---|---|---|---|---|---|---|---|"]
    for name, f in {**loop, **(exo or {})}.items():
        if name.startswith("_") or name == "ratio":
            continue
        ph = f.get("phase", {})
        for tag in ("held", "pred"):
            x = f[tag]
            rows.append(f"| {name}, {'held frame' if tag == 'held' else 'predicted'} | {x['rms_phi1_deg']:.3f} / "
                        f"{x['rms_phi2_deg']:.3f} | {x['max_phi1_deg']:.2f} / {x['max_phi2_deg']:.2f} | "
                        f"{x['rms_hand_mm']:.2f} | {x['rms_phi_moving_deg']:.3f} | "
                        + (f"{ph['rms_ms_from_lock']:.1f} | {ph['lock_after_lift_start_s']:.2f} | " if ph and tag == "pred"
                           else " | | ") + (f"{f['rtf']:.2f} |" if tag == "pred" else " |"))
    text = "## In the loop: the Lidar's outputs at every 1 ms step vs the truth\n\n" + "\n".join(rows) + "\n"
    if exo:
        text += ("\n## exo\n\n| run | M1 std 12-60 s (N m) | ratio to exo_taskphase | RTF |\n|---|---|---|---|\n"
                 + "\n".join(f"| {k} | {exo[k]['M1_std_Nm']:.3f} | {exo['ratio'][k]:.3f} | {exo[k]['rtf']:.2f} |"
                              for k in exo['ratio']) + "\n")
        for k, f in exo.items():
            if k.startswith("exo,"):
                text += (f"\n{k}: M1 std 12-20 s {f['M1_std_12_20s_Nm']:.3f}, from 20 s {f['M1_std_from_20s_Nm']:.3f} "
                         f"N m; phase_valid dropped at {f['phase_valid_dropped_at_s']} s; F_cmd {f['F_cmd_at_fail_N']:.1f} "
                         f"N at 20 s, 0 from {f['F_cmd_zero_from_s']} s on; status 5 in "
                         f"{100 * f['status_5_fraction_after']:.0f} % of the steps after 20 s\n")
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "lidar_report")
    ap.add_argument("--skip-frames", action="store_true", help="skip the per-frame accuracy and timing")
    ap.add_argument("--skip-exo", action="store_true", help="skip the four 60 s exo runs")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    loop = loop_runs(args.out)
    exo = None if args.skip_exo else exo_runs(args.out)
    loop_plot(args.out / "loop_angles.png", loop["_series"])
    text = loop_report(loop, exo) + f"\nLoad: {os.getloadavg()[0]:.1f} (1 min average) at the end, one core pinned.\n"
    (args.out / "loop.md").write_text(text)
    (args.out / "loop.json").write_text(json.dumps({"lidar": {k: v for k, v in loop.items() if not k.startswith("_")},
                                                    "exo": {k: v for k, v in (exo or {}).items()
                                                            if not k.startswith("_")}}, indent=2) + "\n")
    print(text, flush=True)
    if args.skip_frames:
        exit_process(0)
    t, p1, p2 = true_trajectory()
    results = [run("8 sensors", t, p1, p2, 8), run("4 sensors", t, p1, p2, 4),
               run("8 sensors, one dead", t, p1, p2, 8, dead=(2,))]
    picture(args.out / "merged_frame.png", results[0]["_sample"])
    angles_plot(args.out / "angles.png", results)
    head = ("| configuration | frames | valid | RMS phi1 (deg) | RMS phi2 (deg) | RMS hand (mm) | extraction ms "
            "(median/p95) | render+extraction ms (median/p95) |\n|---|---|---|---|---|---|---|---|")
    rows = [f"| {r['config']} | {r['frames']} | {100 * r['valid_fraction']:.0f} % | {r['rms_phi1_deg']:.3f} | "
            f"{r['rms_phi2_deg']:.3f} | {r['rms_hand_mm']:.2f} | {r['extraction_ms_median']:.1f} / "
            f"{r['extraction_ms_p95']:.1f} | {r['render_plus_extraction_ms_median']:.1f} / "
            f"{r['render_plus_extraction_ms_p95']:.1f} |" for r in results]
    prof = "\n".join(f"| {r['config']} | " + " | ".join(f"{v:.2f}" for v in r["profile_ms_median"].values()) + " |"
                     for r in results)
    text = (f"# LiDAR rig report\n\nTask trajectory of `free` (12 s), sigma = 5 mm, 160 x 120 per sensor, 30 Hz, one "
            f"core ({platform.node()}, {os.cpu_count()} cpus).\n\n{head}\n" + "\n".join(rows) + "\n"
            "\nWhere a frame's time goes (median ms per frame):\n\n| configuration | ray casting | registration "
            "(merge) | background removal | chain fit |\n|---|---|---|---|---|\n" + prof + "\n")
    (args.out / "report.md").write_text(text)
    (args.out / "summary.json").write_text(json.dumps([{k: v for k, v in r.items() if not k.startswith("_")}
                                                       for r in results], indent=2) + "\n")
    print(text)
    exit_process(0)


if __name__ == "__main__":
    main()
