"""A sweep's directory: what is in it, and where a sweep may write one.

    DIR/.cosim-sweep          the marker: this directory is a sweep's (JSON: sweep file, name)
    DIR/variants/<id>.toml    each variant as a scenario file (cosim run runs it alone)
    DIR/runs/<id>/            each variant's results, as cosim run writes them (cosim.results_dir)
    DIR/rows/<id>.json        each finished variant's row of the table (what a resumed sweep reuses)
    DIR/models/<id>.*         with [identify]: each variant's surrogate and its validation figures
    DIR/validation/           with [identify]: the validation scenario's results
    DIR/sweep.csv, DIR/sweep.parquet, DIR/plots/*.png   the study (cosim.sweep.table, .plots)

Contract: a sweep writes into DIR only if DIR does not exist, is empty, or holds the
marker of a sweep of the same name (it is resumed, never cleared); never into the working
directory, the home directory or their parents, nor a plain file. Every file it writes
is written whole under a temporary name and renamed (readers never see half a file).
"""
from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from ..config import ScenarioError
from ..results_dir import _protected, existing_parent

MARKER = ".cosim-sweep"


def check(out: Path, name: str) -> None:
    """Raise ScenarioError (file = out) unless the sweep `name` may write into `out`: a sweep's
    directory is resumed by the sweep of the same name only."""
    reason = _protected(out)
    if reason:
        raise ScenarioError(out, "", f"{reason}; name a directory for the sweep")
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise ScenarioError(out, "", "exists and is not a directory; name a directory for the sweep")
        if any(out.iterdir()) and not (out / MARKER).is_file():
            raise ScenarioError(out, "", f"is a non-empty directory that cosim sweep did not write (no {MARKER}); "
                                         "refusing to write into it")
        if (out / MARKER).is_file():
            try:
                other = json.loads((out / MARKER).read_text()).get("name")
            except (OSError, ValueError):
                other = None
            if other != name:
                raise ScenarioError(out, "", f"holds the sweep {other!r}, not {name!r}; name another directory "
                                             "(a sweep's directory is resumed by the same sweep only)")
    parent = out if out.is_dir() else existing_parent(out)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ScenarioError(out, "", f"cannot write there (no write permission: {parent})")


def create(out: Path, sweep_file: Path, name: str) -> None:
    for sub in ("variants", "runs", "rows"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    if not (out / MARKER).is_file():
        write_text(out / MARKER, json.dumps({"written_by": "cosim sweep", "sweep": str(sweep_file),
                                             "name": name}) + "\n")


def replace(path: Path, write: Callable[[str], object]) -> None:
    """`write(tmp)` fills a new file next to `path`, which then replaces `path` in one rename
    (a reader sees the old file or the new one, never half of one), with the permissions of
    a file created under the umask."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text(path: Path, text: str) -> None:
    """`text` into `path`, replaced in one rename."""
    replace(path, lambda tmp: Path(tmp).write_text(text))


def read_row(out: Path, vid: str) -> dict | None:
    """The row a finished variant left, if it is done and its results are complete."""
    try:
        row = json.loads((out / "rows" / f"{vid}.json").read_text())
        summary = json.loads((out / "runs" / vid / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    return row if row.get("status") == "done" and summary.get("complete") else None
