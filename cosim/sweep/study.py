"""A whole study: check the sweep, resume what is done, run the rest on Dask, write the table.

Contract (run_sweep): nothing runs and nothing is written before every variant is checked;
the variants done in an earlier run of the same sweep into the same DIR (same ids: same
resolved inputs) are not run again; each finished variant's row is kept (DIR/rows/) the
moment it finishes, so an interrupted sweep, a lost worker or a killed client lose only
the variants that were running; the table and the plots are written at the end, also
when the sweep was stopped. A local cluster it starts, it closes; a scheduler it was
given, it leaves running.
"""
from __future__ import annotations

import json
import logging
import os
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

from ..config import ScenarioError
from ..signals import StopFlag
from . import layout
from . import table as tables
from .execute import Sweep
from .identification import Identify, identify_task, read_figures
from .identification import parse as parse_identify
from .plots import plot_study
from .progress import Progress
from .spec import SweepSpec, load_sweep
from .variants import Variant, resolve

TABLE_EVERY_S = 5.0            # the table is rewritten at most this often while the sweep runs


def run_sweep(sweep: str | Path | SweepSpec, out: str | Path, scheduler: str | None = None,
              workers: int | None = None, progress: bool = True, stop: StopFlag | None = None):
    """Run a parameter study: every variant of a sweep file as a Dask task.

    Parameters
    ----------
    sweep : str, pathlib.Path or SweepSpec
        A sweep TOML file (docs/sweep.md), or one already loaded with
        ``cosim.sweep.load_sweep``.
    out : str or pathlib.Path
        The study's directory: ``runs/<id>/`` (each variant's results, as ``cosim run``
        writes them), ``variants/<id>.toml`` (each variant as a scenario file),
        ``sweep.csv``, ``sweep.parquet`` and ``plots/``. Running the same sweep into the
        same directory again resumes it: variants already done are not run again.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); its workers run the
        variants. By default a local cluster of process workers is started and closed.
    workers : int, optional
        Number of worker processes of the local cluster (default: the CPU count). Not
        with ``scheduler``.
    progress : bool, default True
        Show done / running / failed and the time left on stderr, and the Dask
        dashboard's address when there is one.
    stop : cosim.signals.StopFlag, optional
        A flag that, once set, stops the sweep: running variants end at their next step
        with what they computed, the others do not start. Without it, Ctrl-C (SIGINT)
        does the same while the sweep runs, and KeyboardInterrupt is raised once the
        table is written.

    Returns
    -------
    pyarrow.Table
        The study table, one row per variant in the sweep's order: its id, its varied
        values, ``status`` (done, failed, timeout, interrupted, error, lost, not run),
        ``error``, ``wall_time_s``, every metric of its summary.json, the FMUs' hashes
        (``sha256.<component>``) and its results directory (``run``); the same as
        ``DIR/sweep.parquet``. ``table.to_pylist()`` gives the rows as dicts.

    Raises
    ------
    cosim.config.ScenarioError
        A bad sweep file (naming the file and the key), a variant the scenario or its
        FMUs refuse, an output directory the sweep may not write into, or a scheduler
        it cannot reach; nothing has run then.

    Examples
    --------
    >>> from cosim.sweep import run_sweep
    >>> t = run_sweep("cosim/sweeps/robustness.toml", "results/robustness", workers=2)
    >>> [r["M1_std_Nm"] for r in t.to_pylist() if r["status"] == "done"]
    """
    spec = sweep if isinstance(sweep, SweepSpec) else load_sweep(sweep)
    out = Path(out).absolute()
    if scheduler is not None and workers is not None:
        raise ScenarioError("--workers", "", "sets the size of the local cluster; not with --scheduler "
                                              "(the scheduler's workers run the variants)")
    if workers is not None and not (isinstance(workers, int) and workers >= 1):
        raise ScenarioError("--workers", "", f"expected an integer >= 1, got {workers!r}")
    layout.check(out, spec.name)
    ident = parse_identify(spec.identify, spec.path) if spec.identify is not None else None
    variants = resolve(spec)
    validation = _validation_variant(spec, ident) if ident else None
    layout.create(out, spec.path, spec.name)
    for v in variants + ([validation] if validation else []):
        f = out / "variants" / f"{v.id}.toml"
        if not f.is_file() or f.read_text() != v.text:
            layout.write_text(f, v.text)

    rows: dict[str, dict] = {}
    todo: list[Variant] = []
    for v in variants:
        r = layout.read_row(out, v.id)
        if r is not None:         # done earlier: its row, at its place in this sweep
            rows[v.id] = r | {"index": v.index} | {n: tables.display(x) for n, x in v.values.items()}
        else:
            todo.append(v)
    unfitted = [v for v in variants if ident is not None and v.id in rows and "fit_1step" not in rows[v.id]]
    own_flag = stop is None
    flag = stop if stop is not None else StopFlag()
    restore = _install(flag) if own_flag else None
    try:
        if progress and len(todo) < len(variants):
            print(f"cosim sweep: {spec.name}: {len(variants) - len(todo)} of {len(variants)} variants done "
                  "earlier, skipped", file=sys.stderr)
        if todo or unfitted:
            _run(spec, out, todo, validation, ident, rows, scheduler, workers, progress, flag, unfitted)
    finally:
        if restore:
            restore()
    for v in variants:
        rows.setdefault(v.id, tables.row(v, "not run", "the sweep was stopped before it started"))
    t = tables.build([rows[v.id] for v in variants], spec.names)
    tables.write(t, out)
    plot_study(t.to_pylist(), spec.names, spec.plots, out / "plots", spec.name)
    if own_flag and flag:
        raise KeyboardInterrupt
    return t


def _install(flag: StopFlag):
    """Route the stop signals to `flag` while the sweep runs (main thread only)."""
    import signal
    if threading.current_thread() is not threading.main_thread():
        return None
    from ..signals import STOP_SIGNALS
    old = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    flag.install()

    def restore():
        for s, h in old.items():
            signal.signal(s, h)
    return restore


def _complete(run: Path) -> bool:
    try:
        return bool(json.loads((run / "summary.json").read_text()).get("complete"))
    except (OSError, ValueError):
        return False


def _validation_variant(spec: SweepSpec, ident: Identify) -> Variant:
    vspec = replace(spec, scenario=ident.validation, names=[], variants=[{}], sources=[{}], plots=[])
    return resolve(vspec)[0]


def _connect(scheduler, workers, jobs: int):
    from distributed import Client, LocalCluster
    if scheduler is not None:
        try:
            return Client(scheduler, timeout=15), None
        except (OSError, TimeoutError) as e:
            raise ScenarioError("--scheduler", "", f"cannot connect to the Dask scheduler at {scheduler}: {e}") from None
        except ValueError as e:
            raise ScenarioError("--scheduler", "", f"not a scheduler address ({e}): {scheduler}") from None
    try:
        import bokeh  # noqa: F401   the dashboard needs it
        dashboard = "127.0.0.1:0"
    except ImportError:
        dashboard = None
    # The worker processes inherit SIGINT ignored (an ignored signal stays ignored across exec,
    # and Python then installs no KeyboardInterrupt handler): Ctrl-C at the terminal reaches the
    # whole process group, and only the client may act on it, by stopping the runs in order.
    import signal
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    # The workers' statistical profiler (a stack sample of the task's thread every 10 ms) is off:
    # it takes CPU from the runs, and the dashboard's profile page is not what a study needs.
    import dask
    try:
        with dask.config.set({"distributed.worker.profile.enabled": False}):
            cluster = LocalCluster(n_workers=min(workers or os.cpu_count() or 1, max(1, jobs)), threads_per_worker=1,
                                   processes=True, host="127.0.0.1", dashboard_address=dashboard,
                                   silence_logs=logging.ERROR)
    finally:
        if main:
            signal.signal(signal.SIGINT, old)
    return Client(cluster), cluster


def _run(spec, out, todo, validation, ident, rows, scheduler, workers, progress, flag, unfitted=()) -> None:
    client, cluster = _connect(scheduler, workers, len(todo) + 1)
    bar = None
    sweep = None
    try:
        if progress:
            info = client.scheduler_info(n_workers=-1)
            link = client.dashboard_link if "dashboard" in info.get("services", {}) else None
            where = f"scheduler {client.scheduler.address}" if cluster is None else "a local cluster"
            n = len(info.get("workers", {}))
            print(f"cosim sweep: {spec.name}: {len(todo)} variant{'' if len(todo) == 1 else 's'} on {where} "
                  f"({n} worker{'' if n == 1 else 's'})"
                  + (f"; dashboard {link}" if link else ""), file=sys.stderr)
        sweep = Sweep(client, spec.name)
        by_id = {v.id: v for v in todo}
        last_table = [time.monotonic()]

        def on_outcome(vid: str, o: dict) -> None:
            if vid not in by_id:            # the validation run
                return
            v = by_id[vid]
            err = v.sweep_error(spec.path, *o["scenario_error"]) if o.get("scenario_error") else o["error"]
            r = tables.row(v, o["status"], err, o["wall_time_s"], o["summary"], task=o)
            rows[vid] = r
            layout.write_text(out / "rows" / f"{vid}.json", json.dumps(_jsonable(r)) + "\n")
            if time.monotonic() - last_table[0] > TABLE_EVERY_S:
                last_table[0] = time.monotonic()
                tables.write(tables.build(list(rows.values()), spec.names), out)

        jobs = [(v.id, str(out / "variants" / f"{v.id}.toml"), str(out / "runs" / v.id)) for v in todo]
        if validation is not None and not _complete(out / "validation" / validation.id):
            jobs.insert(0, (validation.id, str(out / "variants" / f"{validation.id}.toml"),
                            str(out / "validation" / validation.id)))
        bar = Progress(len(jobs), progress)
        outcomes = sweep.execute(jobs, spec.timeout, spec.run_plots, flag, on_outcome, bar.tick)
        if ident is not None and not flag:
            fit = [v for v in by_id.values() if rows.get(v.id, {}).get("status") == "done"] + unfitted
            _identify(client, ident, out, fit, validation, outcomes, rows)
    finally:
        if bar is not None:
            bar.close()
        if sweep is not None:
            sweep.close()
        client.close()
        if cluster is not None:
            cluster.close()


def _identify(client, ident: Identify, out: Path, todo, validation, outcomes, rows) -> None:
    """The [identify] step of every variant done now or earlier without its figures."""
    val_csv = out / "validation" / validation.id / "results.csv"
    if not _complete(val_csv.parent):
        err = (outcomes.get(validation.id) or {}).get("error") or "incomplete"
        for v in todo:
            if rows.get(v.id, {}).get("status") == "done":
                rows[v.id] |= {"status": "error", "error": f"the validation run failed: {err}"}
        return
    (out / "models").mkdir(exist_ok=True)
    need = [v for v in todo if rows.get(v.id, {}).get("status") == "done"]
    futures = {}
    for v in need:
        model = out / "models" / f"{v.id}.npz"
        got = read_figures(model)
        if got is not None and model.is_file():
            rows[v.id] |= got
            continue
        futures[v.id] = client.submit(identify_task, ident, str(out / "runs" / v.id / "results.csv"), str(val_csv),
                                      str(model), pure=False)
    for vid, f in futures.items():
        try:
            res = f.result()
        except Exception as e:
            res = {"error": f"identify: {type(e).__name__}: {e}"}
        if "figures" in res:
            rows[vid] |= res["figures"]
        else:
            rows[vid] |= {"status": "error", "error": res["error"]}
    for v in need:
        layout.write_text(out / "rows" / f"{v.id}.json", json.dumps(_jsonable(rows[v.id])) + "\n")


def _jsonable(r: dict) -> dict:
    from ..runner import strict_json
    return strict_json(r)
