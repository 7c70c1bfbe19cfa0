"""Numeric CSV tables, as `cosim run` writes them and as recorded signals come: one
reader for every model that loads a file (identification data, playback, support
profiles)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


class DataError(ValueError):
    """Unusable data: names the file and what was expected."""


def read_columns(path: str | Path) -> tuple[list[str], np.ndarray]:
    """Header names and the numeric table of a CSV written by `cosim run` (or any CSV
    with a quoted or plain header; lines starting with # before and in the table are
    comments)."""
    path = Path(path)
    try:
        with open(path) as f:
            lines = f.readlines()
    except OSError as e:
        raise DataError(f"{path}: cannot read: {e.strerror}") from None
    k = next((k for k, line in enumerate(lines) if line.strip() and not line.lstrip().startswith("#")), None)
    if k is None:
        raise DataError(f"{path}: no header line (empty, or comments only)")
    names = [n.strip().strip('"') for n in lines[k].strip().split(",")]
    try:
        table = np.loadtxt(lines[k + 1:], delimiter=",", ndmin=2, comments="#")
    except ValueError as e:
        raise DataError(f"{path}: not a numeric CSV table: {e}") from None
    if table.shape[1] != len(names):
        raise DataError(f"{path}: {len(names)} header names but {table.shape[1]} columns")
    return names, table
