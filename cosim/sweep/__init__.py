"""Parameter studies on Dask (`cosim sweep`; docs/sweep.md).

    spec.py            the sweep file: parse, check, expand into variants
    variants.py        each variant as a scenario file of its own, checked, keyed by a hash
    execute.py         the variants as Dask tasks in worker processes (timeout, stop)
    study.py           run_sweep: resume, run, collect, write the table and the plots
    table.py           the study table (sweep.csv, sweep.parquet)
    plots.py           a metric against one varied name (lines) or two (a heat map)
    identification.py  the optional [identify] step (a surrogate per variant, validated)
    layout.py          the sweep directory and where a sweep may write
    progress.py        the progress line on the terminal
"""
from .spec import SweepSpec, load_sweep
from .study import run_sweep

__all__ = ["SweepSpec", "load_sweep", "run_sweep"]
