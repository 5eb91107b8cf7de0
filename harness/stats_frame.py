"""Per-cluster tables moved between cluster-id order and another row order, in parallel.

The packed attributes (:func:`harness.estimators.pack`) take their rows in the VPA
engine's pre-order with :func:`gather_rows`; the statistics' outputs go back by cluster
id with :func:`gather_columns`.

:class:`harness.stats.ExceptionStats` can hold its clusters in the VPA engine's pre-order
rows while its outputs (``clusters``, ``summary``, ``bounds``) are by cluster id. Gathering
one column at a time reads each scattered row once per column (~45 columns);
:func:`gather_columns` reads each row once for all of a table's columns, in parallel over
chunks of ids, and :class:`ById` gathers each table at most once for all the outputs.
Gathering only copies values (and adds the running tile's partial sums as ``a + b``, the
same operation as numpy's), so the outputs are the same bits.
"""

from __future__ import annotations

import numba
import numpy as np

#: Ids per parallel chunk of :func:`gather_columns`.
CHUNK = 4096


@numba.njit(cache=True, parallel=True)
def gather_columns(table, part, slot, out):  # pragma: no cover (compiled)
    """``out[k, i] = table[slot[i], k] (+ part[slot[i], k])``.

    Parameters
    ----------
    table : (C, K) array
        Rows in the accumulators' order.
    part : (C, K) or (0, K) array
        Added to ``table`` when it has rows.
    slot : (C,) int64
        The row of each cluster id.
    out : (K, C) array
        Column k by cluster id, cast to ``out``'s type.
    """
    K, C = out.shape
    for chunk in numba.prange((C + CHUNK - 1) // CHUNK):
        for i in range(chunk * CHUNK, min(C, chunk * CHUNK + CHUNK)):
            r = slot[i]
            if part.shape[0]:
                for k in range(K):
                    out[k, i] = table[r, k] + part[r, k]
            else:
                for k in range(K):
                    out[k, i] = table[r, k]


@numba.njit(cache=True, parallel=True)
def gather_rows(tables, index, out):  # pragma: no cover (compiled)
    """``out[x] = concatenation of table[index[x]]`` over the tuple of (C, K_i) float64
    ``tables``, in parallel over chunks of rows ``x`` (``index`` (C,) int64): each row's
    reads of all the tables at once."""
    C = len(index)
    for chunk in numba.prange((C + CHUNK - 1) // CHUNK):
        for x in range(chunk * CHUNK, min(C, chunk * CHUNK + CHUNK)):
            r, col = index[x], 0
            for table in tables:
                for k in range(table.shape[1]):
                    out[x, col + k] = table[r, k]
                col += table.shape[1]


def columns(
    table: np.ndarray, slot: np.ndarray | None, dtype=None, part: np.ndarray | None = None
) -> np.ndarray:
    """(K, C) column k of the (C, K) ``table`` (plus ``part``, if given and not empty) by
    cluster id, as ``dtype`` (default the table's); a (C,) table gives (C,).

    ``slot`` (C,) is the row of each cluster id, None when rows are ids."""
    t = np.ascontiguousarray(table.reshape(len(table), -1))
    p = t[:0] if part is None or not len(part) else np.ascontiguousarray(part)
    out = np.empty((t.shape[1], t.shape[0]), dtype or t.dtype)
    if slot is None:
        out[:] = (t + p if len(p) else t).T
    else:
        gather_columns(t, p, slot, out)
    return out[0] if table.ndim == 1 else out


class ById(dict):
    """name -> :func:`columns` of the table of that name, gathered on first use.

    Parameters
    ----------
    tables : dict of name -> (table, dtype, part)
        What :func:`columns` gathers for each name (``dtype`` and ``part`` may be None).
    slot : (C,) int64 or None
        The row of each cluster id.
    """

    def __init__(self, tables: dict[str, tuple], slot: np.ndarray | None) -> None:
        super().__init__()
        self.tables, self.slot = tables, slot

    def __missing__(self, name: str) -> np.ndarray:
        table, dtype, part = self.tables[name]
        value = self[name] = columns(table, self.slot, dtype, part)
        return value
