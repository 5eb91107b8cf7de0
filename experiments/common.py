"""Shared plumbing of the experiment entries: model → tree → attributes, report folder setup.

No math: this wires library stages together (caching the hierarchy by
content hash) and reports which models were skipped; and the radiosity benchmarks'
shared helpers (saved references, per-object errors, model variants, stage timers).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import resource
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from harness import select
from harness.api import load
from harness.attributes import ClusterAttrs
from harness.config import Config
from harness.directions import sphere_directions
from harness.errors import ModelNotFound
from harness.mesh import Mesh
from harness.report import Report, write_run_info
from harness.stages import bar_disable
from harness.tree import ClusterTree

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Prepared:
    """One model ready for the estimators."""

    spec: str
    mesh: Mesh
    tree: ClusterTree
    attrs: ClusterAttrs
    seconds: float
    cached: bool


def prepare(spec: str, config: Config) -> Prepared:
    """Load ``spec``, build (or load the cached) hierarchy, compute the attributes."""
    t0 = time.perf_counter()
    m = load(spec, weights=config.hierarchy)
    attrs = m.attributes
    return Prepared(spec, m.mesh, m.tree, attrs, time.perf_counter() - t0, bool(m.tree_from_cache))


def models(config: Config, skipped: list[str], desc: str) -> Iterator[Prepared]:
    """Prepared models of the config in order, with a progress bar; missing ones are skipped.

    A model that is not on the search path is appended to ``skipped`` (with the
    reason) instead of failing the run: real models are optional.
    """
    for spec in tqdm(config.models, desc=desc, unit="model", disable=bar_disable()):
        try:
            yield prepare(spec, config)
        except ModelNotFound as exc:
            log.warning("skipping %s: %s", spec, exc)
            skipped.append(f"{spec} (not found on the model search path)")


def directions(config: Config) -> np.ndarray:
    """The config's direction set."""
    return sphere_directions(config.directions.count, config.directions.method)


def start(config: Config, title: str) -> Report:
    """A fresh report in ``config.out_dir`` with the resolved config and environment saved."""
    write_run_info(config, config.out_dir)
    return Report(config.out_dir, title)


def skipped_note(report: Report, skipped: list[str], loaded: bool = True) -> bool:
    """Say which models were skipped (if any) and whether none loaded; returns ``loaded``."""
    if skipped:
        report.text("**Skipped models:** " + "; ".join(skipped) + ".")
    if not loaded:
        report.text("No model could be loaded.")
    return loaded


def tree_note(items: list[Prepared]) -> str:
    """One line per model: faces, tree depth, time to prepare."""
    return "\n".join(
        f"* `{p.spec}`: {p.mesh.n_faces} faces, {p.tree.n_nodes} clusters, max depth "
        f"{int(p.tree.depth.max())}; hierarchy {'from cache' if p.cached else 'built'}, "
        f"prepared in {p.seconds:.2f} s"
        for p in items
    )


@dataclass(frozen=True)
class PairParams:
    """The cluster pair of :func:`harness.select.choose_pair`: the minimal "small flat"
    cluster with ≥ ``min_faces`` faces and its nearest ancestor with ≥ ``ancestor_factor``
    × the faces (parameters shared by the pair figures)."""

    min_faces: int = 32
    ancestor_factor: float = 4.0


def chosen_pairs(
    config: Config, skipped: list[str], desc: str
) -> Iterator[tuple[Prepared, int, int, dict[str, np.ndarray]]]:
    """Per loadable model (:func:`models`): the model, its small flat cluster, that cluster's
    ancestor, and the RMS errors the choice used (``config.params`` a :class:`PairParams`)."""
    p = config.params
    for m in models(config, skipped, desc):
        flat, anc, rms = select.choose_pair(
            m.tree, m.attrs, directions(config), p.min_faces, p.ancestor_factor
        )
        yield m, flat, anc, rms


def cluster_columns(m: Prepared, c: int, label: str) -> dict[str, object]:
    """The leading columns of a chosen cluster's rows: model, cluster, label, depth, faces."""
    return {
        "model": m.spec,
        "cluster": c,
        "label": label,
        "depth": int(m.tree.depth[c]),
        "n_faces": int(m.tree.sizes[c]),
    }


def write_frames(
    report: Report, skipped: list[str], frames: list[pd.DataFrame], stem: str, **columns: object
) -> pd.DataFrame | None:
    """The per-model frames as one, with constant ``columns`` added, written to
    ``<stem>.csv``; None (after :func:`skipped_note` says so) when no model loaded."""
    if not skipped_note(report, skipped, bool(frames)):
        return None
    df = pd.concat(frames, ignore_index=True)
    for name, value in columns.items():
        df[name] = value
    report.csv(df, stem)
    return df


def found_models(names: Sequence[str], models: str | None) -> list[str]:
    """The ``names`` on the model search path ``models``; says which were skipped."""
    from harness.models import find_model

    found = [m for m in names if find_model(m, models) is not None]
    missing = [m for m in names if m not in found]
    if missing:
        print(f"not found on the model search path (skipped): {', '.join(missing)}")
    return found


def measure_each(
    specs: Sequence[str],
    measure: Callable[..., dict],
    args: tuple,
    describe: Callable[[dict], str],
    out: Path,
) -> Path:
    """A benchmark's rows: ``measure(spec, *args)`` for each spec in a fresh spawned process
    (its timings and peak RSS are its own), one printed line per row (``describe``), the
    rows written to the CSV ``out``."""
    from harness.io import atomic_write_csv

    ctx = multiprocessing.get_context("spawn")
    rows = []
    for spec in specs:
        with ctx.Pool(1) as pool:
            rows.append(pool.apply(measure, (spec, *args)))
        print(describe(rows[-1]), flush=True)
    atomic_write_csv(out, pd.DataFrame(rows))
    print(f"wrote {out} ({os.cpu_count()} CPUs)")
    return out


def staged(fn: Callable[[], object], stages: dict[str, tuple[str, str]]):
    """Run ``fn()`` with the CPU seconds (process clock: every thread) of some functions.

    ``stages`` maps a column name to ``(module, name)``: the function as that module looks
    it up (``"harness.radiosity.state", "make_links"``, or a method
    ``"harness.radiosity.state", "SolverState.sweep"``), wrapped with a timer for the call
    (a handful of attributes, so no profiler overhead); nested stages include their callees,
    a name the module lacks counts 0. Returns ``(result, wall s, CPU s, {column: CPU s})``.
    """
    import functools
    import importlib

    cols = dict.fromkeys(stages, 0.0)
    patched = []

    def timer(col, f):
        @functools.wraps(f)
        def run(*a, **k):
            c0 = time.process_time()
            try:
                return f(*a, **k)
            finally:
                cols[col] += time.process_time() - c0

        return run

    for col, (module, name) in stages.items():
        owner = importlib.import_module(module)
        *path, attr = name.split(".")
        for part in path:
            owner = getattr(owner, part, None)
        if owner is None or not hasattr(owner, attr):
            log.warning("staged: %s has no %s (column %s stays 0)", module, name, col)
            continue
        patched.append((owner, attr, getattr(owner, attr)))
        setattr(owner, attr, timer(col, getattr(owner, attr)))
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        out = fn()
    finally:
        for owner, attr, f in reversed(patched):
            setattr(owner, attr, f)
    return out, time.perf_counter() - t0, time.process_time() - c0, cols


def peak_mb() -> float:
    """Peak resident memory of this process so far, MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# --- the radiosity benchmarks (bench_radiosity, bench_radiosity_versus) ------------------

MODEL_OBJECT = "buddha"
"""The statue of the room_buddha scenes: its per-object and per-quintile errors are reported."""

SOLVER_STAGES = {
    "cpu_direct": ("harness.radiosity.state", "face_direct"),
    "cpu_links": ("harness.radiosity.state", "make_links"),
    "cpu_link_rays": ("harness.radiosity.links", "visibility"),
    "cpu_transfers": ("harness.radiosity.state", "SolverState.transfers"),
    "cpu_sweeps": ("harness.radiosity.state", "SolverState.sweep"),
    "cpu_output": ("harness.radiosity.state", "SolverState.faces"),
    "cpu_pair_gather": ("harness.radiosity.solver", "final_gather"),
    "cpu_final_rays": ("harness.radiosity.solver", "ray_gather"),
}
"""CPU seconds per solver stage (:func:`~experiments.common.staged`): direct light at the
faces; link evaluation (oracle and transfer samples, of which ``cpu_link_rays`` their
visibility rays and ``cpu_transfers`` the kept links' transfer samples); the gather /
push-pull sweeps; the per-face output; the final pair and ray gathers."""


def _scene_with(scene, name: str, vertices: np.ndarray, faces: np.ndarray):
    """The scene with object ``name``'s mesh replaced (scene units)."""
    from harness.mesh import from_arrays
    from harness.radiosity.scene import SceneObject, make_scene

    objs = []
    for o in scene.objects:
        if o.name == name:
            m = from_arrays(vertices, faces, name=name, normalise=False)
            o = SceneObject(o.name, m, o.reflectance, o.emission)
        objs.append(o)
    return make_scene(objs, source=scene.source)


def variant(scene, size: str | int):
    """The scene with its model at ~10k (decimated), ~100k (as is) or ~1.6M (subdivided),
    or decimated to about ``size`` faces (an int)."""
    o = next(o for o in scene.objects if o.name == MODEL_OBJECT)
    v, f = o.mesh.vertices, o.mesh.faces
    if size == "10k" or isinstance(size, int):
        import fast_simplification

        keep = 0.1 if size == "10k" else min(1.0, size / len(f))
        v, f = fast_simplification.simplify(v, f, target_reduction=1.0 - keep)
    elif size == "1.6M":
        from harness.procedural import midpoint_subdivide

        for _ in range(2):
            v, f = midpoint_subdivide(v, f)
    return _scene_with(scene, MODEL_OBJECT, np.asarray(v, np.float64), np.asarray(f, np.int64))


def saved_reference(scene, ref_dir: Path, rays: int):
    """Saved reference faces (B, noise) and its seconds; computed and saved when missing."""
    from harness.io import atomic_write_csv
    from harness.radiosity.output import read_faces_csv, write_faces_csv

    faces = ref_dir / "faces.csv"
    if faces.is_file():
        ref = read_faces_csv(faces)
        if len(ref) != scene.n_faces or not np.allclose(ref["area"], scene.areas, rtol=1e-6):
            raise SystemExit(f"{faces}: not a reference of {scene.source}")
        info = pd.read_csv(ref_dir / "reference.csv").iloc[0]
        B = ref[["B_r", "B_g", "B_b"]].to_numpy()
        noise = ref[["noise_r", "noise_g", "noise_b"]].to_numpy()
        return B, noise, float(info["seconds"]), int(info["rays"]), int(info["rays_per_face"])
    from harness.radiosity.reference import reference_solve

    r = reference_solve(scene, rays_per_face=rays, seed=0)
    write_faces_csv(faces, scene, r.B, r.noise)
    row = {"seconds": r.seconds, "rays": r.rays, "rays_per_face": rays}
    atomic_write_csv(ref_dir / "reference.csv", pd.DataFrame([row]))
    return r.B, r.noise, r.seconds, r.rays, rays


def per_object(scene, B: np.ndarray, B_ref: np.ndarray) -> dict[str, float]:
    """Object-relative luminance L1 / L2 / L∞ and bias per object, and the statue's L1 per
    brightness quintile (``L1_<object>``, ``L1_<model>_q1`` darkest ... ``_q5``)."""
    from harness.radiosity.compare import breakdown

    objects = np.array(scene.names, dtype=object)[scene.face_object]
    g = breakdown(B, B_ref, scene.areas, objects)
    out = {}
    for row in g.itertuples():
        if row.scope == "object":
            for k in ("L1", "L2", "Linf", "bias"):
                out[f"{k}_{row.object}"] = getattr(row, k)
        elif row.scope == "quintile" and row.object == MODEL_OBJECT:
            out[f"L1_{row.object}_q{row.quintile}"] = row.L1
    return out


def save_png(fig, path: Path, dpi: int = 120) -> None:
    """Lay out a matplotlib figure, write it to ``path`` as PNG atomically and close it."""
    import matplotlib.pyplot as plt

    from harness.io import atomic_path

    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    plt.close(fig)
