"""Atomic output: write to a temporary file beside the target, then rename.

A run with several output files stages them in a temporary folder beside the
target folder (:func:`output_folder`) and swaps it in at the end, so a run's
outputs appear together or not at all and no file of an earlier run survives
beside them. Output paths are checked (:func:`check_output_dir`,
:func:`check_output_file`) before any computation. Files get the permissions
the umask gives (``mkstemp`` alone would leave them 0600).
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import tempfile
from collections import deque
from collections.abc import Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from harness.errors import HarnessError

log = logging.getLogger(__name__)


@contextmanager
def atomic_path(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto ``path`` on success."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=suffix)
    os.fchmod(fd, 0o666 & ~_umask())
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
    """Write ``obj`` as indented JSON atomically; NaN and infinities become ``null``."""
    text = json.dumps(_json_safe(obj), indent=2, sort_keys=True, default=str, allow_nan=False)
    atomic_write_text(path, text + "\n")


def _json_safe(obj: object) -> object:
    """``obj`` with non-finite floats replaced by None (JSON has no NaN)."""
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist())
    if isinstance(obj, np.integer | np.bool_):
        return obj.item()
    return obj


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _blocking_file(path: Path) -> Path | None:
    """The first existing non-folder on the way from ``path`` up to the root, if any."""
    for p in [path, *path.parents]:
        if p.exists() or p.is_symlink():
            return None if p.is_dir() else p
    return None


def check_output_dir(path: str | Path, what: str = "--out") -> Path:
    """Refuse an output folder that is a file, lies under a file, or cannot be created.

    Also refuses the working folder and its ancestors (:func:`output_folder`
    moves the old folder away). Returns the path.
    """
    p = Path(path)
    block = _blocking_file(p)
    if block is not None:
        detail = "is a file" if block == p else f"{block} is a file"
        raise HarnessError(f"{what} {p}: {detail}, not a folder")
    cwd = Path.cwd().resolve()
    if p.resolve() == cwd or p.resolve() in cwd.parents:
        raise HarnessError(f"{what} {p}: is the working folder or holds it (choose a subfolder)")
    existing = next(q for q in [p, *p.parents] if q.exists())
    if not os.access(existing, os.W_OK | os.X_OK):
        raise HarnessError(f"{what} {p}: {existing} is not writable")
    return p


def check_output_file(path: str | Path, what: str = "--out") -> Path:
    """Refuse an output file that is a folder, lies under a file or in an unwritable folder."""
    p = Path(path)
    if p.is_dir():
        raise HarnessError(f"{what} {p}: is a folder, not a file")
    block = _blocking_file(p.parent)
    if block is not None:
        raise HarnessError(f"{what} {p}: {block} is a file, not a folder")
    existing = next(q for q in p.parents if q.exists())
    if not os.access(existing, os.W_OK | os.X_OK):
        raise HarnessError(f"{what} {p}: {existing} is not writable")
    return p


MARKER = ".harness-run"
"""Empty file that marks a folder written by :func:`output_folder` (safe to replace)."""


@contextmanager
def output_folder(path: str | Path, what: str = "--out") -> Iterator[Path]:
    """Stage a run's outputs in a new folder beside ``path``; swap it in on success.

    Yields the empty staging folder. On normal exit it replaces ``path``: an
    earlier run's folder (it holds :data:`MARKER`) is removed; a folder with
    anything else is kept, renamed ``<path>.old-<n>`` (with a warning), so no
    file of the user's is lost and none survives beside the new outputs. On any
    exception the staging folder is deleted and ``path`` is left as it was.
    ``path`` is checked first (:func:`check_output_dir`).
    """
    target = check_output_dir(path, what)
    created = [p for p in [target.parent, *target.parent.parents] if not p.exists()]
    target.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.tmp-"))
    try:
        os.chmod(stage, 0o777 & ~_umask())
        (stage / MARKER).touch()
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        for p in created:  # folders made for the run, innermost first
            try:
                p.rmdir()
            except OSError:
                break
        raise
    old = None
    if target.is_dir() and any(target.iterdir()) and not (target / MARKER).exists():
        k = 1
        while target.with_name(f"{target.name}.old-{k}").exists():
            k += 1
        keep = target.with_name(f"{target.name}.old-{k}")
        os.replace(target, keep)
        log.warning("%s %s held files of no harness run: moved to %s", what, target, keep)
    elif target.exists():
        old = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.old-"))
        os.replace(target, old / "run")
    os.replace(stage, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def unique_names(names: list[str]) -> list[str]:
    """``names`` made distinct by appending ``-2``, ``-3``, … to repeats (order kept)."""
    seen: set[str] = set()
    out = []
    for name in names:
        new, k = name, 1
        while new in seen:
            k += 1
            new = f"{name}-{k}"
        seen.add(new)
        out.append(new)
    return out


def atomic_savez(path: str | Path, compress: bool = True, /, **arrays: np.ndarray) -> None:
    """``np.savez_compressed`` (``np.savez`` without ``compress``) to ``path`` atomically."""
    with atomic_path(path, suffix=".npz") as tmp:
        (np.savez_compressed if compress else np.savez)(tmp, **arrays)


CSV_CHUNK = 1 << 12
"""Rows formatted at a time by :func:`atomic_write_csv` (its memory: a few copies of one
chunk's text per thread)."""
CSV_THREADS = 2
"""Threads formatting chunks of :func:`atomic_write_csv` (Arrow's kernels release the GIL)."""


def atomic_write_csv(
    path: str | Path, frame, by_index: Mapping[str, tuple[np.ndarray, str]] | None = None
) -> None:
    """Write a pandas DataFrame as CSV atomically (no index column).

    The text reads back with ``pandas.read_csv`` to the same values and dtypes as
    ``frame.to_csv(index=False)`` would give: floats in their shortest round-trip form
    (integral ones with ``.0``), empty fields for NaN and missing values, ``True`` /
    ``False`` for booleans, fields quoted only when they hold a comma, quote or line
    break (``\r`` included, which pandas leaves bare). Numbers are formatted by Arrow's
    C++ kernels, not pandas' per-value formatting, for speed on million-row tables
    (``python -m experiments.bench_csv`` compares the two), chunks of rows on
    :data:`CSV_THREADS` threads, written in order.
    Frames with other column types (dates, say) go through ``to_csv``.

    ``by_index`` names columns that are a table's values taken at an index column,
    ``{name: (values, index_name)}`` (``frame[name] == values[frame[index_name]]``,
    negative indices counting from the end): their fields are ``values``' formatted once
    and taken by index, in each chunk where the column is that (checked bit for bit; other
    chunks are formatted value by value).
    """
    columns = [_column_values(frame.iloc[:, i]) for i in range(frame.shape[1])]
    lookups: list[tuple | None] = [None] * len(columns)
    for name, (values, index) in (by_index or {}).items():
        j, values = frame.columns.get_loc(name), np.asarray(values)
        column = columns[j]
        if _is_numpy(column) and values.dtype == column.dtype and _fast_kind(values.dtype):
            if len(values):
                lookups[j] = (values, frame[index].to_numpy(), _csv_fields(values))
    with atomic_path(path) as tmp:
        if not all(not _is_numpy(c) or _fast_kind(c.dtype) for c in columns):
            frame.to_csv(tmp, index=False)
            return
        with open(tmp, "wb") as out, ThreadPoolExecutor(CSV_THREADS) as pool:
            out.write((",".join(_quoted(str(c)) for c in frame.columns) + "\n").encode())
            pending: deque[Future] = deque()
            for i in range(0, len(frame), CSV_CHUNK):
                pending.append(pool.submit(_csv_chunk, columns, lookups, i, len(frame)))
                if len(pending) > CSV_THREADS:  # a bounded look-ahead: memory of a few chunks
                    out.write(pending.popleft().result())
            while pending:
                out.write(pending.popleft().result())


def _csv_chunk(
    columns: list[np.ndarray], lookups: list[tuple | None], i: int, n_rows: int
) -> bytes | memoryview:
    """The CSV lines of rows ``i .. i + CSV_CHUNK - 1`` of the columns (``lookups``: see
    ``by_index`` of :func:`atomic_write_csv`)."""
    n = min(n_rows, i + CSV_CHUNK) - i
    pairs = zip(columns, lookups, strict=True)
    fields = [_chunk_fields(c[i : i + CSV_CHUNK], lk, i) for c, lk in pairs]
    if not fields:
        return b"\n" * n
    if all(isinstance(f, pa.Scalar) for f in fields):  # (the join needs one array)
        fields[0] = pa.array([fields[0].as_py()] * n, pa.string())
    if len(fields) > 1:
        rows = pc.binary_join_element_wise(*fields, ",")
    else:  # a lone empty field is written quoted, or the row would be blank
        rows = pc.if_else(pc.equal(fields[0], ""), '""', fields[0])
    return _lines(rows)


def _lines(rows) -> memoryview:
    """The UTF-8 bytes of an Arrow string array's values, each followed by a line break,
    straight from Arrow's buffer (no Python string per row)."""
    text = pc.binary_join_element_wise(rows, pa.scalar(""), "\n")  # row + "\n" + ""
    _, offsets, data = text.buffers()
    first, last = np.frombuffer(offsets, np.int32)[[text.offset, text.offset + len(text)]]
    return memoryview(data)[first:last]


def _column_values(column: pd.Series):
    """A column's values: an Arrow string column (pandas' default ``str``) as its Arrow array
    (no Python string per row: ~2 s for the 3.2M rows of the 1.6M statue's model name), any
    other as a numpy array."""
    if isinstance(column.dtype, pd.StringDtype) and column.dtype.storage == "pyarrow":
        values = pa.array(column.array)
        return values.combine_chunks() if isinstance(values, pa.ChunkedArray) else values
    return column.to_numpy()


def _is_numpy(values) -> bool:
    return isinstance(values, np.ndarray)


def _chunk_fields(values: np.ndarray, lookup: tuple | None = None, i: int = 0):
    """:func:`_csv_fields` of a chunk of a column (rows ``i..``), or the one field as an
    Arrow scalar when every value of the chunk is the same (the same bits, the same
    string): a model's name, the all-zero columns of the bounds that hold; or the fields of
    a ``lookup`` (``values, index, fields``) taken by index where the chunk is those
    values."""
    if len(values) and _constant(values):
        return _csv_fields(values[:1])[0]
    if lookup is not None:
        table, index, text = lookup
        at = index[i : i + len(values)].astype(np.int64)
        at[at < 0] += len(table)
        if ((at >= 0) & (at < len(table))).all() and _same_bits(table[at], values):
            return text.take(pa.array(at))
    return _csv_fields(values)


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether ``a`` and ``b`` hold the same values (floats bit for bit)."""
    if a.dtype.kind == "f":
        return a.tobytes() == b.tobytes()
    return bool(np.asarray(a == b).all())


def _constant(values: np.ndarray) -> bool:
    """Whether all of ``values`` are the first one: floats bit for bit (0.0 is not −0.0, NaN
    payloads count), objects only when all are equal ``str`` values."""
    if not _is_numpy(values):  # Arrow strings
        return values.null_count == 0 and pc.count_distinct(values).as_py() == 1
    kind = values.dtype.kind
    if kind == "f":
        bits = values.view(f"i{values.dtype.itemsize}")
        return bool((bits == bits[0]).all())
    if kind == "O":
        return isinstance(values[0], str) and bool(np.asarray(values == values[0]).all())
    return bool((values == values[0]).all())


def _fast_kind(dtype: np.dtype) -> bool:
    """Column types :func:`atomic_write_csv` formats itself."""
    return dtype.kind in "iubO" or (dtype.kind == "f" and dtype.itemsize >= 4)


def _quoted(text: str) -> str:
    """A CSV field as ``csv.QUOTE_MINIMAL`` writes it."""
    if any(ch in text for ch in ',"\n\r'):
        return '"' + text.replace('"', '""') + '"'
    return text


def _with_point(values: np.ndarray):
    """Integral floats of magnitude below 1e9 as ``"5.0"``, an Arrow string array."""
    digits = pc.cast(pa.array(values.astype(np.int64)), pa.string())
    return pc.binary_join_element_wise(digits, ".0", "")


def _csv_fields(values: np.ndarray):
    """One column's CSV fields as an Arrow string array (see :func:`atomic_write_csv`);
    ``values`` numpy, or Arrow strings (:func:`_column_values`)."""
    if not _is_numpy(values):
        return _string_fields(pc.cast(values, pa.string()))
    kind = values.dtype.kind
    if kind == "f":
        # only finite integral values can print without ".", "e" ("5", "-0", not "1e+16"):
        # Arrow's work on those rows alone
        whole = np.isfinite(values) & (values == np.trunc(values))
        # float64 integers below 1e9 (not -0): Arrow prints their integer digits, so the
        # integer kernel (cheaper) and ".0" give the same text
        small = whole & (np.abs(values) < 1e9) & ~((values == 0) & np.signbit(values))
        small &= values.dtype.itemsize == 8
        if small.all():
            return _with_point(values)
        text = pc.cast(pa.array(values), pa.string())
        if small.any():
            text = pc.replace_with_mask(text, pa.array(small), _with_point(values[small]))
        whole &= ~small
        if whole.any():
            sub = pc.filter(text, whole)
            bare = pc.invert(pc.or_(pc.match_substring(sub, "."), pc.match_substring(sub, "e")))
            sub = pc.if_else(bare, pc.binary_join_element_wise(sub, ".0", ""), sub)
            text = pc.replace_with_mask(text, pa.array(whole), sub)
        nan = np.isnan(values)
        if nan.any():
            text = pc.replace_with_mask(text, pa.array(nan), pa.array([""] * int(nan.sum())))
        return text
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
    return _string_fields(arr)


def _string_fields(arr):
    """The CSV fields of an Arrow string array: quoted where needed, nulls empty."""
    quoted = pc.binary_join_element_wise('"', pc.replace_substring(arr, '"', '""'), '"', "")
    text = pc.if_else(pc.match_substring_regex(arr, '[,"\n\r]'), quoted, arr)
    return pc.fill_null(text, "")
