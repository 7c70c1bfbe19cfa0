"""`cosim identify` and `cosim validate`: surrogate models from results CSVs."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .config import ScenarioError


class CliError(ScenarioError):
    """Bad command-line input: one line, exit status 2."""

    def __init__(self, message: str):
        super().__init__("cosim", "", message)

    def __str__(self):
        return self.message


def _period_samples(arg: str, data) -> int:
    from models.sysid.data import estimate_period
    if arg == "auto":
        seconds = estimate_period(data.y, data.dt)
    else:
        try:
            seconds = float(arg)
        except ValueError:
            raise CliError(f"--period: expected seconds or 'auto', got {arg!r}") from None
    if seconds < 0:
        raise CliError(f"--period must be >= 0 s, got {seconds}")
    k = round(seconds / data.dt)
    if seconds and abs(k * data.dt - seconds) > 1e-6 * seconds:
        raise CliError(f"--period {seconds} s is not a whole number of model samples of {data.dt} s")
    return k


def build_identifier(args, data):
    from models.sysid import ARX, DMDc, ERA, HAVOKc, N4SID
    P = _period_samples(args.period, data)
    q = args.delays
    p = q if args.input_delays is None else args.input_delays
    if args.segments and args.method != "havokc":
        raise CliError(f"--segments: only for --method havokc, not {args.method}")
    if args.method == "havokc":
        if args.segments and not P:
            raise CliError(f"--segments {args.segments}: phase segments need the task period (--period)")
        return HAVOKc(q=q, p=p, period=P, rank=args.rank, segments=args.segments)
    if args.method == "arx":
        return ARX(na=q, nb=p + 1, period=P)
    if args.method == "dmdc":
        return DMDc(rank=args.rank)
    if args.method == "era":
        return ERA(order=args.order, lags=q)
    return N4SID(order=args.order, block_rows=args.block_rows)


def cmd_identify(args) -> int:
    from models.sysid import DataError, load_csv
    out = Path(args.out)
    if out.exists() and not args.force:
        raise CliError(f"{out}: exists; pass --force to replace it")
    try:
        data = load_csv(args.results, args.input, args.output, resample=args.resample)
        data = data.resampled(args.dt) if args.dt else data
        identifier = build_identifier(args, data)
        model = identifier.fit(data).model
    except (DataError, ValueError) as e:
        raise CliError(str(e)) from None
    saved = model.save(out)
    m = model.meta
    print(f"{args.method}: {model.nx} states, dt = {model.dt:g} s, "
          + (f"rank {m['rank']}, " if "rank" in m else "") + (f"order {m['order']}, " if "order" in m else "")
          + (f"period {m.get('period_samples', 0) * model.dt:g} s, " if m.get("period_samples") else "")
          + (f"{m['segments']} phase segments, " if m.get("segments") else "")
          + f"identified in {m['fit_time_s']:.3f} s from {data.n} samples -> {saved}")
    return 0


def cmd_validate(args) -> int:
    from models.sysid import DataError, load_csv, load_model, validation_figures
    try:
        model = load_model(args.model)
        meta = model.meta
        data = load_csv(args.results, meta["input_names"], meta["output_names"], resample=args.resample)
        data = data.resampled(model.dt)
        figures = validation_figures(model, data, args.horizon)
    except (DataError, ValueError, KeyError) as e:
        raise CliError(f"{e}") from None
    series = figures.pop("_series")
    report = {"model": str(args.model), "method": meta.get("method"), "data": str(args.results),
              "states": model.nx, "dt": model.dt, "fit_time_s": meta.get("fit_time_s"),
              "max_abs_eigenvalue": float(np.max(np.abs(model.eigenvalues()))) if model.nx <= 2000 else None,
              **figures}
    print(f"{meta.get('method')} on {args.results}: fit_1step {figures['fit_1step']:.2f} %, "
          f"fit_horizon ({figures['horizon_s']:g} s) {figures['fit_horizon']:.2f} %, "
          f"fit_freerun {figures['fit_freerun']:.2f} %")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2, default=float) + "\n")
    if args.plot:
        plot_validation(Path(args.plot), data, model, series, report)
    return 0


def plot_validation(path: Path, data, model, series, report) -> None:
    from .plots import plt, save_figure
    t = np.arange(data.n) * data.dt
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    names = {"1step": "one-step prediction", "horizon": f"{report['horizon_s']:g} s-ahead prediction",
             "freerun": "free-run simulation"}
    for ax, (kind, (k, yhat)) in zip(axes, series.items()):
        ax.plot(t, data.y[:, 0], color="0.3", lw=0.8, label="measured")
        ax.plot(t[k], yhat[:, 0], lw=0.8, label=f"{names[kind]} (fit {report[f'fit_{kind}']:.1f} %)")
        ax.set_ylabel(data.output_names[0])
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"{report['method']} ({report['states']} states) on {Path(report['data']).name}")
    save_figure(fig, path)


def add_parsers(sub) -> None:
    ide = sub.add_parser("identify", help="identify a linear surrogate from a results CSV")
    ide.add_argument("results", help="CSV with a time column (as written by cosim run)")
    ide.add_argument("--input", action="append", required=True, help="input column (repeat for several)")
    ide.add_argument("--output", action="append", required=True, help="output column (repeat for several)")
    ide.add_argument("--method", required=True, choices=["havokc", "era", "n4sid", "dmdc", "arx"])
    ide.add_argument("--out", required=True, help="model file (.npz)")
    ide.add_argument("--dt", type=float, default=0.01, help="model sample period, s (block means; default 0.01)")
    ide.add_argument("--delays", type=int, default=50, help="output delays q (HAVOKc, ARX) / OKID lags (ERA)")
    ide.add_argument("--input-delays", type=int, default=None, help="past-input delays p (default: --delays)")
    ide.add_argument("--period", default="0", help="task period in s for the periodic embedding, 'auto', or 0")
    ide.add_argument("--rank", type=int, default=None, help="HAVOKc/DMDc rank (default: the rank rule)")
    ide.add_argument("--segments", type=int, default=0,
                     help="HAVOKc with --period: task-phase segments of the dynamics (default 0: time-invariant)")
    ide.add_argument("--order", type=int, default=None, help="ERA/N4SID order (default: Gavish-Donoho)")
    ide.add_argument("--block-rows", type=int, default=20, help="N4SID block rows")
    ide.add_argument("--resample", action="store_true", help="interpolate non-uniform samples onto a uniform grid")
    ide.add_argument("--force", action="store_true", help="replace an existing model file")
    ide.set_defaults(func=cmd_identify)
    val = sub.add_parser("validate", help="fit figures of a model on a results CSV")
    val.add_argument("model", help="model file (.npz) from cosim identify")
    val.add_argument("results", help="CSV with the model's input and output columns")
    val.add_argument("--horizon", type=float, default=0.5, help="prediction horizon for fit_horizon, s")
    val.add_argument("--json", help="write the figures to this JSON file")
    val.add_argument("--plot", help="write a PNG of measured vs predicted output")
    val.add_argument("--resample", action="store_true", help="interpolate non-uniform samples onto a uniform grid")
    val.set_defaults(func=cmd_validate)
