"""The study table: one row per variant, written as DIR/sweep.csv and DIR/sweep.parquet.

Columns, in this order (declared once here, both files written from the same pyarrow table):
  id, index                  the variant's hash key and its place in the sweep's expansion
  <varied names>             its values as the sweep file gives them (a swap: the FMU given)
  status                     STATUSES
  error                      why it did not finish ("" when done)
  wall_time_s                wall time of its task in the worker (set-up, run, writing results)
  cpu_time_s                 the CPU time of its task's thread (the run): below wall_time_s when
                             the machine is shared
  worker, started, ended     the worker that ran it, and when (Unix time, s)
  time_reached_s, real_time_factor, rows   from its summary.json
  <metrics>                  every metric of its summary.json (nested ones as a.b, lists as a[0]),
                             then those of the sweep's [identify] step
  sha256.<component>         the hash of each FMU it ran
  run                        its results directory, relative to DIR
A variant without a value in some column (a metric its run did not reach) has it empty
(null). Both files are replaced in one rename each: a reader never sees half a table.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from . import layout

STATUSES = ("done", "failed", "timeout", "interrupted", "error", "lost", "not run")
# done: complete; failed: an FMU error stopped the run (results so far in its folder);
# timeout: stopped at the sweep's timeout (results so far kept); interrupted: the sweep was
# stopped (Ctrl-C); error: refused before it stepped or an exception in the task; lost: its
# worker died; not run: the sweep ended before it started.


def metric_names() -> list[str]:
    """The metrics cosim.metrics.scenario_metrics can give (a run that records every default
    signal over two task cycles), flattened as in the table."""
    import numpy as np

    from ..metrics import DEFAULT_SIGNALS, scenario_metrics
    cols = ["time", *DEFAULT_SIGNALS.values()]
    n = 400
    a = np.zeros(n, dtype=[(c, float) for c in cols])
    a["time"] = np.arange(n) * 0.03
    a[DEFAULT_SIGNALS["phase"]] = (np.arange(n) / 200.0) % 1.0
    names = list(flatten(scenario_metrics(a)))
    from .identification import METRICS
    return names + list(METRICS)


def flatten(metrics: dict, prefix: str = "") -> dict[str, Any]:
    """Scalar metrics by name; nested tables as a.b, lists as a[0], the `signals` map left out."""
    out: dict[str, Any] = {}
    for k, v in metrics.items():
        if not prefix and k == "signals":
            continue
        if isinstance(v, dict):
            out |= flatten(v, f"{prefix}{k}.")
        elif isinstance(v, (list, tuple)):
            out |= flatten({f"{k}[{j}]": x for j, x in enumerate(v)}, prefix)
        else:
            out[f"{prefix}{k}"] = None if isinstance(v, float) and not math.isfinite(v) else v
    return out


def display(value: Any) -> Any:
    return value["fmu"] if isinstance(value, dict) else value


def row(variant, status: str, error: str = "", wall_time: float | None = None, summary: dict | None = None,
        extra: dict | None = None, task: dict | None = None) -> dict:
    """The table row of a variant (its summary.json if it has one; `extra`: the [identify] figures)."""
    r: dict[str, Any] = {"id": variant.id, "index": variant.index}
    r |= {name: display(v) for name, v in variant.values.items()}
    r |= {"status": status, "error": error, "wall_time_s": wall_time}
    r |= {k: (task or {}).get(k) for k in ("cpu_time_s", "worker", "started", "ended")}
    s = summary or {}
    r |= {"time_reached_s": s.get("time_reached"), "real_time_factor": s.get("real_time_factor"),
          "rows": s.get("rows")}
    r |= flatten(s.get("metrics", {}))
    r |= extra or {}
    r |= {f"sha256.{name}": c.get("sha256") for name, c in s.get("components", {}).items()}
    r["run"] = f"runs/{variant.id}"
    return r


def build(rows: list[dict], names: list[str]):
    """The pyarrow table of the rows, in expansion order, columns as declared above."""
    import pyarrow as pa
    rows = sorted(rows, key=lambda r: r["index"])
    head = ["id", "index", *names, "status", "error", "wall_time_s", "cpu_time_s", "worker", "started", "ended",
            "time_reached_s", "real_time_factor", "rows"]
    rest: dict[str, None] = {}
    for r in rows:
        rest |= {k: None for k in r if k not in head and not k.startswith("sha256.") and k != "run"}
    tail = list(dict.fromkeys(k for r in rows for k in r if k.startswith("sha256."))) + ["run"]
    columns = head + list(rest) + tail
    data = {c: [_cell(r.get(c)) for r in rows] for c in columns}
    for c, values in data.items():   # integers among floats (a grid 0, 0.5, 1; a metric 0): floats
        if any(isinstance(v, float) for v in values):
            data[c] = [float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in values]
    return pa.table({c: pa.array(v) for c, v in data.items()})


def _cell(v: Any) -> Any:
    if isinstance(v, (dict, list)):
        return json.dumps(v)
    return v


def write(table, out: Path) -> tuple[Path, Path]:
    """DIR/sweep.csv and DIR/sweep.parquet, each replaced in one rename."""
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq
    paths = out / "sweep.csv", out / "sweep.parquet"
    layout.replace(paths[0], lambda tmp: pcsv.write_csv(table, tmp))
    layout.replace(paths[1], lambda tmp: pq.write_table(table, tmp))
    return paths

