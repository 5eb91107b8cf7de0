"""Content-addressed cache of stage results (hierarchies, ray results, ...).

A stage hashes everything its result depends on — input arrays, parameters and
a code version string — with :func:`content_key`, and stores the result at
:func:`cache_path` ``(kind, key, suffix)``: ``<root>/<kind>/<key><suffix>``.
The root is ``$HARNESS_CACHE_DIR`` if set, else ``.cache`` in the working
directory. Writers must write atomically (:mod:`harness.io`), so a reader
never sees a half-written entry; a reader that cannot parse an entry treats it
as a miss.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path

import numpy as np


def cache_root(cache_dir: str | Path | None = None) -> Path:
    """The cache root: ``cache_dir``, else ``$HARNESS_CACHE_DIR``, else ``.cache``."""
    if cache_dir is not None:
        return Path(cache_dir)
    return Path(os.environ.get("HARNESS_CACHE_DIR") or ".cache")


def content_key(*parts: object) -> str:
    """SHA-256 hex digest of ``parts``, each tagged with its type and length.

    Parameters
    ----------
    *parts : ndarray, bytes, str, int, float, bool, None, dataclass, or tuple/list of these
        Arrays hash their dtype, shape and C-order bytes, so equal values in a
        different dtype or shape give a different key. Floats hash their exact
        ``repr``.

    Raises
    ------
    TypeError
        For a part of another type (it could not be hashed reproducibly).
    """
    h = hashlib.sha256()
    for part in parts:
        _feed(h, part)
    return h.hexdigest()


def _feed(h: hashlib._Hash, part: object) -> None:
    if isinstance(part, np.ndarray):
        head = f"ndarray:{part.dtype.str}:{part.shape}"
        data = np.ascontiguousarray(part).tobytes()
    elif isinstance(part, bytes | bytearray | memoryview):
        head, data = "bytes", bytes(part)
    elif isinstance(part, str):
        head, data = "str", part.encode()
    elif part is None or isinstance(part, bool | int | float | np.integer | np.floating):
        head, data = f"scalar:{type(part).__name__}", repr(part).encode()
    elif dataclasses.is_dataclass(part) and not isinstance(part, type):
        h.update(f"dataclass:{type(part).__qualname__}:".encode())
        for f in dataclasses.fields(part):
            _feed(h, f.name)
            _feed(h, getattr(part, f.name))
        return
    elif isinstance(part, tuple | list):
        h.update(f"seq:{len(part)}:".encode())
        for p in part:
            _feed(h, p)
        return
    else:
        raise TypeError(f"content_key: cannot hash a {type(part).__name__}")
    h.update(f"{head}:{len(data)}:".encode())
    h.update(data)


def cache_path(kind: str, key: str, suffix: str = "", cache_dir: str | Path | None = None) -> Path:
    """Where the entry ``key`` of stage ``kind`` lives (the folder is not created)."""
    return cache_root(cache_dir) / kind / f"{key}{suffix}"
