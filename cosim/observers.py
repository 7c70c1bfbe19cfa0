"""Observers: record the exchanged values while the master runs.

Every fetched output lives in the master's OutputArena: one contiguous array
per C type, which the master's FMI calls fill. The Recorder copies each of
those arrays into a preallocated table, one numpy assignment per type and row,
no per-variable or per-component Python work in the loop. Results come out as
a numpy structured array with a `time` field and `component.variable` fields,
the layout fmpy uses.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .components import Component, OutputArena


class Recorder:
    def __init__(self, arena: OutputArena, components: dict[str, Component], columns: list[tuple[str, str]],
                 start: float, step: float, n_steps: int, every: int):
        self.start, self.step, self.every = start, step, every
        self.n_rows = n_steps // every + 1
        self.rows = 0
        kinds = [k for k, a in arena.arrays.items() if len(a)]
        self._tables = [(arena.arrays[k], np.empty((self.n_rows, len(arena.arrays[k])), arena.arrays[k].dtype))
                        for k in kinds]
        self._where = {}         # (comp, var) -> (table index, column)
        for cname, comp in components.items():
            for block in comp.outputs.values():
                kind, offset = block.arena_place
                if block.n and kind is not None:
                    self._where.update({(cname, k): (kinds.index(kind), offset + j) for k, j in block.index.items()})
        missing = [c for c in columns if c not in self._where]
        if missing:
            raise ValueError(f"not fetched by the master: {missing}")
        self.columns = columns

    def sample(self) -> None:
        """Copy the current values into the next row."""
        r = self.rows
        for values, table in self._tables:
            table[r] = values
        self.rows = r + 1

    @property
    def times(self) -> np.ndarray:
        # exact multiples of the step, as the master steps them
        return self.start + np.arange(self.rows) * self.every * self.step

    def result(self) -> np.ndarray:
        """Structured array: `time` then one field per recorded variable, float64 (Real, Integer,
        Boolean) or object (String: Python str)."""
        names = ["time"] + [f"{c}.{v}" for c, v in self.columns]
        kinds = [np.float64] + [object if self._tables[self._where[cv][0]][1].dtype == object else np.float64
                                for cv in self.columns]
        out = np.empty(self.rows, dtype=list(zip(names, kinds)))
        out["time"] = self.times
        for (c, v), name in zip(self.columns, names[1:]):
            b, j = self._where[(c, v)]
            out[name] = self._tables[b][1][:self.rows, j]
        return out


def write_csv(path: Path, result: np.ndarray) -> None:
    """Write a result in the layout of fmpy.util.write_csv (quoted header), which
    fmpy.util.read_csv reads back; %.17g so that doubles round-trip exactly, and
    numpy does the formatting in bulk."""
    names = result.dtype.names
    strings = [n for n in names if result.dtype[n] == object]
    with open(path, "w") as f:
        f.write(",".join(f'"{n}"' for n in names) + "\n")
        if not strings:
            table = np.column_stack([result[n] for n in names]) if len(result) else np.zeros((0, len(names)))
            np.savetxt(f, table, delimiter=",", fmt="%.17g")
            return
        # String columns quoted, an inner quote doubled (RFC 4180)
        cols = [np.char.add(np.char.add('"', np.char.replace(result[n].astype(str), '"', '""')), '"')
                if n in strings else np.char.mod("%.17g", result[n]) for n in names]
        for row in zip(*cols):
            f.write(",".join(row) + "\n")
