"""Atomic output: write to a temporary file beside the target, then rename."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc


@contextmanager
def atomic_path(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto ``path`` on success."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def atomic_write_json(path: str | Path, obj: object) -> None:
    """Write ``obj`` as indented JSON atomically."""
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def atomic_savez(path: str | Path, **arrays: np.ndarray) -> None:
    """``np.savez_compressed`` to ``path`` atomically."""
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **arrays)


CSV_CHUNK = 1 << 16
"""Rows formatted at a time by :func:`atomic_write_csv`."""


def atomic_write_csv(path: str | Path, frame) -> None:
    """Write a pandas DataFrame as CSV atomically (no index column).

    The text reads back with ``pandas.read_csv`` to the same values and dtypes as
    ``frame.to_csv(index=False)`` would give: floats in their shortest round-trip form
    (integral ones with ``.0``), empty fields for NaN and missing values, ``True`` /
    ``False`` for booleans, fields quoted only when they hold a comma, quote or line
    break (``\r`` included, which pandas leaves bare). Numbers are formatted by Arrow's
    C++ kernels, several times faster than pandas' per-value formatting, which took
    most of a 100k-face model's ``harness exceptions`` run outside the statistics.
    Frames with other column types (dates, say) go through ``to_csv``.
    """
    columns = [frame.iloc[:, i].to_numpy() for i in range(frame.shape[1])]
    with atomic_path(path) as tmp:
        if not all(_fast_kind(c.dtype) for c in columns):
            frame.to_csv(tmp, index=False)
            return
        with open(tmp, "w", newline="") as out:
            out.write(",".join(_quoted(str(c)) for c in frame.columns) + "\n")
            for i in range(0, len(frame), CSV_CHUNK):
                fields = [_csv_fields(c[i : i + CSV_CHUNK]) for c in columns]
                if not fields:
                    out.write("\n" * (min(len(frame), i + CSV_CHUNK) - i))
                    continue
                if len(fields) > 1:
                    rows = pc.binary_join_element_wise(*fields, ",")
                else:  # a lone empty field is written quoted, or the row would be blank
                    rows = pc.if_else(pc.equal(fields[0], ""), '""', fields[0])
                out.write("\n".join(rows.to_pylist()) + "\n")


def _fast_kind(dtype: np.dtype) -> bool:
    """Column types :func:`atomic_write_csv` formats itself."""
    return dtype.kind in "iubO" or (dtype.kind == "f" and dtype.itemsize >= 4)


def _quoted(text: str) -> str:
    """A CSV field as ``csv.QUOTE_MINIMAL`` writes it."""
    if any(ch in text for ch in ',"\n\r'):
        return '"' + text.replace('"', '""') + '"'
    return text


def _csv_fields(values: np.ndarray):
    """One column's CSV fields as an Arrow string array (see :func:`atomic_write_csv`)."""
    kind = values.dtype.kind
    if kind == "f":
        arr = pa.array(values)
        text = pc.cast(arr, pa.string())
        integral = pc.invert(pc.match_substring_regex(text, "[.eni]"))  # "5", "-0"
        text = pc.if_else(integral, pc.binary_join_element_wise(text, ".0", ""), text)
        return pc.if_else(pc.is_nan(arr), "", text)
    if kind in "iu":
        return pc.cast(pa.array(values), pa.string())
    if kind == "b":
        return pa.array(np.where(values, "True", "False"))
    try:  # all strings (or missing): quoted where needed by Arrow's kernels
        arr = pa.array(values, type=pa.string(), from_pandas=True)
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        missing = pd.isna(values)
        fields = ["" if m else _quoted(str(v)) for v, m in zip(values, missing, strict=True)]
        return pa.array(fields, type=pa.string())
    quoted = pc.binary_join_element_wise('"', pc.replace_substring(arr, '"', '""'), '"', "")
    text = pc.if_else(pc.match_substring_regex(arr, '[,"\n\r]'), quoted, arr)
    return pc.fill_null(text, "")
