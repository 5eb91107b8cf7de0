"""Refined statues for the scaling benchmark: midpoint subdivision plus seeded noise, as PLY.

Run ``.venv/bin/python -m experiments.refine_model MESH --levels 1 2 --noise 1e-4 --out DIR``:
every level splits each triangle into four (the 1-to-4 midpoint subdivision of
:func:`harness.procedural.midpoint_subdivide`), then moves every vertex
added by that level along a seeded Gaussian of standard deviation ``noise`` (in
the normalised units of :mod:`harness.mesh`, where the model's radius is 0.5), so
the refined faces are not coplanar: a flat subdivision would give the ray engine
exactly coplanar neighbours, which a real scan never has. Writes
``DIR/<name>_<faces/1000>k.ply`` (binary, normalised coordinates) per level, e.g.
``happy_buddha_400k.ply`` and ``happy_buddha_1600k.ply`` from ``happy_buddha_100k``.
Keep the files outside the repository (``results/`` is git-ignored).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import numpy as np


def refine(
    vertices: np.ndarray, faces: np.ndarray, levels: int, noise: float, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """``levels`` midpoint subdivisions, each level's new vertices jittered by N(0, noise²).

    Returns
    -------
    vertices : (V', 3) float64
    faces : (4**levels · F, 3) int64
    """
    from harness.procedural import midpoint_subdivide

    rng = np.random.default_rng(seed)
    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    for _ in range(levels):
        n_old = len(v)
        v, f = midpoint_subdivide(v, f)
        v[n_old:] += rng.normal(0.0, noise, (len(v) - n_old, 3))
    return v, f


def refined_name(name: str, n_faces: int) -> str:
    """``happy_buddha_100k`` with 400,000 faces -> ``happy_buddha_400k``."""
    base = re.sub(r"_\d+k$", "", name)
    return f"{base}_{n_faces // 1000}k"


def write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Binary little-endian PLY (float32 vertices would round the noise away: float64)."""
    from harness.io import atomic_path

    head = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(vertices)}\nproperty double x\nproperty double y\n"
        f"property double z\nelement face {len(faces)}\n"
        "property list uchar int vertex_indices\nend_header\n"
    ).encode()
    rec = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    rec["n"], rec["v"] = 3, faces
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(head)
        fh.write(np.ascontiguousarray(vertices, "<f8").tobytes())
        fh.write(rec.tobytes())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.refine_model")
    ap.add_argument("mesh", help="mesh file or model name (e.g. happy_buddha_100k)")
    ap.add_argument("--levels", type=int, nargs="+", default=[1, 2], help="subdivision levels")
    ap.add_argument("--noise", type=float, default=1e-4, help="vertex noise (normalised units)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--models", help="model search path")
    ap.add_argument("--out", default="results/models", help="output folder")
    args = ap.parse_args(argv)

    from harness.models import resolve_model

    mesh = resolve_model(args.mesh, args.models)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for level in args.levels:
        v, f = refine(mesh.vertices, mesh.faces, level, args.noise, args.seed)
        path = out / f"{refined_name(mesh.name, len(f))}.ply"
        write_ply(path, v, f)
        print(f"{path}: {len(f)} faces, {len(v)} vertices")
    return 0


if __name__ == "__main__":
    sys.exit(main())
