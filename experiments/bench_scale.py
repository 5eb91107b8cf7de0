"""Scaling benchmark of ``harness exceptions``: 100k, 400k and 1.6M faces, stage by stage.

Run ``.venv/bin/python -m experiments.bench_scale [--models PATH] [--refined DIR]``. The
refined statues come from ``python -m experiments.refine_model happy_buddha_100k --levels 1 2
--noise 1e-4 --out DIR`` (made here first when missing). Every model runs as the command a
user types, ``harness exceptions MESH -q --profile FILE`` (484 directions, centroid VPA), in
a fresh process with an empty hierarchy cache (the hierarchy is built), one after another.
Beside each run's ``table4.csv`` it records:

* ``stages.csv``: one row per (model, stage): ``load``, ``hierarchy``, ``attributes``,
  ``rays_stats`` (VPA and statistics), ``frame`` (the clusters table), ``write`` (CSVs),
  and ``startup`` (the rest of the process's wall time: imports, numba's cache, exit);
  with Dask also ``workers_ready``, ``merge``, ``workers_close`` and each task's
  ``task_prepare`` and ``task_rays_stats`` (its worker's CPU; not part of the startup sum);
  wall and CPU seconds, cores (CPU-s / wall), peak RSS during the stage, and bytes per
  face: (stage peak − base) / faces, with base the whole-process peak of the same command
  on the 1,012-face teacup (Python, numpy, numba, embree: the fixed part); and each
  stage's exponent of CPU-s against faces (``cpu_exponent``, same value in its rows).
* ``bench_scale.csv``: one row per model: faces, wall, CPU-s (the process and the children
  it waited for, from ``wait4``), cores, peak RSS (the largest stage peak: the driver's
  alone with Dask), bytes per face above the base, steal share of the machine's
  CPU time during the run, the exponents of wall and CPU-s against faces fitted by
  least squares in log-log over all models (same value in every row), and the cached
  hierarchy's mean and max leaf depth (the attributes' box pass costs F · mean depth).

``state_bytes.csv``: bytes per face of each structure alive during the rays + statistics
stage, from the ``nbytes`` of the real arrays of the 100k Buddha (the per-node structures
have two rows per face).

``--kernels D`` instead profiles the kernels of the rays + statistics stage on the first D
directions (``kernels.csv``: CPU-s, wall, CPU-ns per face and direction, CPU exponent;
:func:`kernel_profile`). ``--functions`` instead profiles the functions of the hierarchy
and attributes stages in one process (``functions.csv``: CPU-s, wall, the tree's mean
leaf depth and face visits of the box pass per face, each function's CPU exponent).

With ``--executor dask`` the models of ``--dask-sizes`` (default 400k) also run with
``--executor dask`` (a 2-worker ``LocalCluster``, started by the command) and the rows
say so, with ``identical`` telling whether its ``table4.csv`` (timing columns aside) and
``clusters.csv`` equal the local run's bit for bit.

The machine is shared: ``machine_cores`` is the CPU time of all its processes during the
run over the wall time (2 = saturated) and ``others_cores`` the part not this run's, so a
low ``cores`` with a high ``others_cores`` means other work took the cores.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

BASE = "happy_buddha_100k"
TEACUP = "teacup_newell_1040"
TIMING_COLUMNS = ("seconds", "hierarchy_cached")


def run_cli(mesh: str, out: Path, extra: list[str], env: dict[str, str]) -> dict:
    """``harness exceptions MESH`` in a fresh process: wall, CPU-s, peak RSS, steal, stages."""
    from harness.stages import steal_jiffies

    prof = out / "profile.csv"
    cmd = [sys.executable, "-m", "harness.cli", "exceptions", mesh, "-q", "--out", str(out),
           "--profile", str(prof), *extra]  # fmt: skip
    busy0, steal0 = steal_jiffies()
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed with exit code {proc.returncode}")
    busy, steal = (a - b for a, b in zip(steal_jiffies(), (busy0, steal0), strict=True))
    cpu = usage.ru_utime + usage.ru_stime
    machine = busy / os.sysconf("SC_CLK_TCK") / wall
    stages = pd.read_csv(prof)
    # the stages reset the kernel's peak RSS (which ru_maxrss reads) at each start
    peak = max(usage.ru_maxrss / 1024.0, float(stages["peak_rss_mb"].max()))
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "cores": cpu / wall,
        "machine_cores": machine,
        "others_cores": machine - cpu / wall,
        "peak_rss_mb": peak,
        "steal_pct": 100.0 * steal / (busy + steal) if busy + steal > 0 else float("nan"),
        "stages": stages,
    }


def state_bytes(spec: str, block: int = 32) -> pd.DataFrame:
    """Bytes per face of each structure alive during the rays + statistics stage (``nbytes``
    of the real arrays of ``spec``; per-block arrays for ``block`` directions)."""
    from harness.attributes import compute_attributes
    from harness.config import StatsConfig
    from harness.estimators import pack
    from harness.hierarchy import cached_hierarchy
    from harness.pipeline import load_for_run
    from harness.stats import ExceptionStats
    from harness.vpa import pre_order_nodes
    from harness.vpa.engine import TRACE_DIRS, Setup, internal_rows
    from harness.vpa.tree_queries import kid_boxes, lca_table, preorder

    mesh = load_for_run(spec)
    tree, _ = cached_hierarchy(mesh)
    attrs = compute_attributes(mesh, tree)
    order = pre_order_nodes(tree)
    packed = pack(attrs, order)
    stats = ExceptionStats(attrs.A, attrs.n_faces, 484, StatsConfig(), order)
    stats._tiles_for(0, block)  # (a block that ends inside a sum tile keeps its partial sums)
    setup = Setup(mesh, tree, np.eye(3), "centroid", 1, 0)
    st, lg, node = lca_table(tree.left, tree.right, tree.end, tree.depth, tree.n_faces, True)
    kid = kid_boxes(setup.box, tree.left, tree.right, node, tree.n_faces)
    node_at, right_at, _, split_slot = preorder(
        tree.left, tree.right, tree.root, tree.n_faces, node
    )
    kids, split_row, _ = internal_rows(node_at, right_at, split_slot, tree.n_faces)
    C, F = tree.n_nodes, mesh.n_faces

    def size(*arrays) -> int:
        return sum(a.nbytes for a in arrays)

    groups = {
        # (the walk drops the mesh's cached corner coordinates and centres)
        "mesh": size(mesh.vertices, mesh.faces, mesh.area_normals, mesh.areas),
        "tree": size(*tree.arrays().values()),
        "attributes (freed after packing)": size(attrs.S, attrs.frame, attrs.center,
                                                 attrs.half_extents, attrs.side_areas,
                                                 attrs.nupa_obb, attrs.nupa_world),
        "packed attributes": packed.rows.nbytes,
        "nupa plan": size(*(a for a in packed.plan.arrays() if isinstance(a, np.ndarray))),
        "statistics": size(stats.A, stats.n_faces, stats.n_exc, stats.dx_max, stats.dx_argmax,
                           stats._sums, stats._part, stats._nviol, stats._worst, stats.order),
        # (the engine frees setup.box once kid_boxes has copied its rows, the pre-order slots
        # and the splits' nodes once it has its internal rows, and their node ids with the
        # statistics reading the rows in place)
        "vpa tables": size(setup.pts, setup.af, st, lg, kid, kids, split_row),
        # the engine's rows of the internal nodes, read in place by the statistics; a count
        # row per thread
        "vpa block (internal rows)": block * (C - F) * 8,
        "row scratch (2 threads)": 2 * (C - F) * 4,
        # the NUPA is summed inside the statistics kernel: a row per unit root and top node
        # per block, and a stack of the deepest unit's height per task (2 threads)
        "nupa unit and top rows": block * 8 * (len(packed.plan.units) + len(packed.plan.top)
                                               + 2 * (packed.plan.height + 1)),
        # the pairs' int32 DFS positions and one int32 split per ray (centroid: a ray per pair),
        # of the engine's TRACE_DIRS directions at a time
        "front pairs and splits": 8 * _front_count(setup.af, TRACE_DIRS),
    }  # fmt: skip
    return pd.DataFrame(
        {"structure": list(groups), "bytes_per_face": [v / F for v in groups.values()]}
    )


def _front_count(af: np.ndarray, block: int) -> int:
    from harness.directions import sphere_directions
    from harness.vpa.engine import _count_front

    counts = np.zeros(block, np.int64)
    _count_front(af, sphere_directions(484)[:block].copy(), counts, 0, block)
    return int(counts.sum())


def function_profile(spec: str) -> list[dict]:
    """CPU and wall seconds of each function of the hierarchy and attributes stages on one
    model (in this process; numba compiled beforehand on the teacup), with the tree's
    mean leaf depth and Σ_c n_faces[c] / F (the box pass's face visits per face)."""
    import harness.attributes as at
    import harness.hierarchy as hi
    from harness.attributes_box import box_pass
    from harness.merge_costs import dual_graph, face_moments
    from harness.pipeline import load_for_run
    from harness.tree import from_merges

    rows: list[dict] = []

    def timed(name: str, f, *a):
        c0, w0 = time.process_time(), time.perf_counter()
        r = f(*a)
        rows.append({"function": name, "cpu_s": time.process_time() - c0,
                     "wall_s": time.perf_counter() - w0})  # fmt: skip
        return r

    mesh = timed("load", load_for_run, spec)
    pairs, length = timed("dual_graph", dual_graph, mesh)
    mom = timed("face_moments", face_moments, mesh)
    eu, ev = np.ascontiguousarray(pairs[:, 0]), np.ascontiguousarray(pairs[:, 1])
    left, right, joined = timed("contraction", hi._contract, mom, eu, ev, length, 1.0, 1.0, 1.0)
    tree = timed("from_merges", from_merges, mesh.n_faces, left, right, joined)
    an, tris = mesh.area_normals, mesh.triangles
    mean, m2 = timed("corner_moments", at._bottom_up_moments, tris, tree.left, tree.right)
    frame = timed("frames", at._frames, m2, tree.range_sums(an))
    timed("box_pass", box_pass, mesh, tree, frame, mean)
    timed("compute_attributes", at.compute_attributes, mesh, tree)
    depth = tree.depth[: tree.n_faces]
    shape = {
        "model": mesh.name,
        "faces": mesh.n_faces,
        "mean_leaf_depth": float(depth.mean()),
        "max_depth": int(depth.max()),
        "visits_per_face": tree.sizes.sum() / mesh.n_faces,
    }
    return [{**shape, **r} for r in rows]


def write_function_profile(specs: list[str], out_root: Path) -> int:
    """:func:`function_profile` of each model into ``out_root/functions.csv``."""
    from harness.io import atomic_write_csv

    function_profile("procedural:teacup")  # compiles
    frame = pd.DataFrame([r for spec in specs for r in function_profile(spec)])
    for _, group in frame.groupby("function"):
        frame.loc[group.index, "cpu_exponent"] = fit_exponent(group["faces"], group["cpu_s"])
    atomic_write_csv(out_root / "functions.csv", frame)
    print(frame.to_string(index=False))
    return 0


def kernel_profile(spec: str, n_dirs: int = 64, block: int = 32) -> list[dict]:
    """CPU and wall seconds of each kernel of the rays + statistics stage on the first
    ``n_dirs`` of the 484 directions (centroid VPA, the hierarchy from the cache or built).

    A profiling replica of :func:`harness.vpa.engine.shared_blocks`'s loop: the same
    kernels on the same arrays, but the statistics run after each block instead of beside
    the next block's rays, so each kernel's CPU time is its own (``statistics`` includes the
    NUPA, summed inside it). ``per_face_dir_ns`` is
    CPU-ns per face and direction (per face for the once-per-model steps)."""
    import harness.vpa.engine as eng
    from harness.attributes import compute_attributes
    from harness.config import StatsConfig
    from harness.directions import sphere_directions
    from harness.estimators import pack
    from harness.hierarchy import cached_hierarchy
    from harness.pipeline import load_for_run
    from harness.rays import RayScene
    from harness.stats import ExceptionStats
    from harness.vpa import VpaRows, pre_order_nodes
    from harness.vpa.tree_queries import BOX_PAD, kid_boxes, lca_table, preorder, table_shift

    rows: dict[str, list[float]] = {}

    def timed(name: str, f, *a, **kw):
        c0, w0 = time.process_time(), time.perf_counter()
        r = f(*a, **kw)
        acc = rows.setdefault(name, [0.0, 0.0])
        acc[0] += time.process_time() - c0
        acc[1] += time.perf_counter() - w0
        return r

    mesh = load_for_run(spec)
    tr, _ = cached_hierarchy(mesh)
    attrs = timed("attributes", compute_attributes, mesh, tr)
    order = timed("pre_order", pre_order_nodes, tr)
    packed = timed("pack", pack, attrs, order)
    dirs = sphere_directions(484)[:n_dirs].copy()
    stats = ExceptionStats(attrs.A, attrs.n_faces, n_dirs, StatsConfig(), order)
    del attrs
    setup = timed("vpa_setup", eng.Setup, mesh, tr, dirs, "centroid", 1, 0)
    st, lg, node = timed(
        "lca_table", lca_table, tr.left, tr.right, tr.end, tr.depth, tr.n_faces, True
    )
    kid = timed("kid_boxes", kid_boxes, setup.box, tr.left, tr.right, node, tr.n_faces)
    node_at, right_at, _, split_slot = timed(
        "preorder", preorder, tr.left, tr.right, tr.root, tr.n_faces, node
    )
    kids, split_row, _ = timed(
        "internal_rows", eng.internal_rows, node_at, right_at, split_slot, tr.n_faces
    )
    slots = (kids, split_row)
    tables = np.array([st.ctypes.data, st.shape[1], st.shape[0], lg.ctypes.data,
                       kid.ctypes.data, tr.n_faces, table_shift(st)], np.int64)  # fmt: skip
    val_t = np.empty((block, len(kids)))
    no_counts = np.empty((0, 0), np.int32)
    with RayScene(mesh, 2, order=tr.order) as scene:
        for j0 in range(0, n_dirs, block):
            dblk = np.ascontiguousarray(setup.dirs[j0 : j0 + block])
            rblk = np.ascontiguousarray(setup.rdirs[j0 : j0 + block])
            d = len(dblk)
            for c0 in range(0, d, eng.TRACE_DIRS):  # as eng._trace_block
                c1 = min(c0 + eng.TRACE_DIRS, d)
                dc, rc = dblk[c0:c1], rblk[c0:c1]
                parts = eng._split(c1 - c0, scene.threads)
                starts, pp = timed("front_pairs", eng.front_pairs, scene, setup.af, dc, parts)
                for ja, jb in eng._chunks(starts, 1):
                    r0, r1 = int(starts[ja]), int(starts[jb])
                    split = np.empty(r1 - r0, np.int32)
                    items = eng.tile_items(starts, pp, 1, ja, jb, mesh.n_faces, scene.threads)
                    timed(
                        "walk", eng.pmap, scene, eng._walk_tile, items, scene.fn_packet,
                        scene.handle, eng._shared_filter.address, tables, starts, pp, 1, split,
                        r0, setup.pts, rc, setup.launch, BOX_PAD,
                    )  # fmt: skip
                    jparts = [(ja + a, ja + b) for a, b in eng._split(jb - ja, scene.threads)]
                    timed("rows", eng.pmap, scene, eng._rows, jparts, starts, pp, 1, split, r0,
                          slots, setup.af, dc, val_t[c0:c1], no_counts)  # fmt: skip
            vpa_rows = VpaRows(val_t[:d], setup.dirs[j0 : j0 + d], 1)
            timed("statistics", stats.add_estimators, j0, packed, dblk, vpa_rows)
    depth = tr.depth[: tr.n_faces]
    once = {"attributes", "pre_order", "pack", "vpa_setup", "lca_table", "kid_boxes", "preorder",
            "internal_rows"}  # fmt: skip
    return [
        {"model": mesh.name, "faces": mesh.n_faces, "directions": n_dirs,
         "mean_leaf_depth": float(depth.mean()), "kernel": k, "cpu_s": c, "wall_s": w,
         "per_face_dir_ns": 1e9 * c / mesh.n_faces / (1 if k in once else n_dirs)}
        for k, (c, w) in rows.items()
    ]  # fmt: skip


def write_kernel_profile(specs: list[str], out_root: Path, n_dirs: int, block: int) -> int:
    """:func:`kernel_profile` of each model into ``out_root/kernels.csv``."""
    from harness.io import atomic_write_csv

    kernel_profile("procedural:teacup", 32, block)  # compiles
    frame = pd.DataFrame([r for spec in specs for r in kernel_profile(spec, n_dirs, block)])
    frame.insert(3, "block", block)
    for _, group in frame.groupby("kernel"):
        frame.loc[group.index, "cpu_exponent"] = fit_exponent(group["faces"], group["cpu_s"])
    atomic_write_csv(out_root / "kernels.csv", frame)
    print(frame.to_string(index=False))
    return 0


def tree_shape(cache_dir: Path) -> dict[str, float]:
    """Mean and max leaf depth of the hierarchy a run cached; every cluster's faces are
    visited once by the attributes' box pass, Σ_c n_faces[c] = F · (mean leaf depth + 1)."""
    from harness.tree import load_tree

    (path,) = cache_dir.glob("hierarchy/*.npz")
    tree = load_tree(path)
    depth = tree.depth[: tree.n_faces]
    return {"mean_leaf_depth": float(depth.mean()), "max_depth": int(depth.max())}


def same_results(a: Path, b: Path) -> bool:
    """``table4.csv`` (timing columns aside) and ``clusters.csv`` of two runs equal exactly."""
    ta, tb = (pd.read_csv(p / "table4.csv").drop(columns=list(TIMING_COLUMNS)) for p in (a, b))
    return ta.equals(tb) and (a / "clusters.csv").read_bytes() == (b / "clusters.csv").read_bytes()


def fit_exponent(faces: np.ndarray, values: np.ndarray) -> float:
    """Slope of log(values) against log(faces) (least squares); NaN below two points."""
    if len(faces) < 2:
        return float("nan")
    return float(np.polyfit(np.log(faces), np.log(values), 1)[0])


def run_models(args: argparse.Namespace, paths: dict[str, str]) -> tuple[list, list]:
    """An unmeasured warm-up (the teacup PLY), the teacup base, then every size of
    ``args.sizes`` (and the Dask runs of ``args.dask_sizes``) with :func:`run_cli`: the rows
    of ``bench_scale.csv`` and the stage frames of ``stages.csv``."""
    env = dict(os.environ)
    stage_rows, rows = [], []
    with tempfile.TemporaryDirectory(prefix="bench_scale_") as tmp:
        # unmeasured, so that neither the base nor the first model includes numba compiling
        # what its cache lacks: a file, as procedural models skip the mesh check
        run_cli(TEACUP, Path(tmp) / "warm", [], {**env, "HARNESS_CACHE_DIR": f"{tmp}/cache_warm"})
        base_run = run_cli("procedural:teacup", Path(tmp) / "teacup", [],
                           {**env, "HARNESS_CACHE_DIR": f"{tmp}/cache_teacup"})  # fmt: skip
        base_mb = base_run["peak_rss_mb"]
        print(f"base: teacup peak RSS {base_mb:.0f} MB")
        for size in args.sizes:
            mesh = str(Path(paths[size]).resolve())
            runs = [("local", [])]
            if args.executor == "dask" and size in args.dask_sizes:
                runs.append(("dask", ["--executor", "dask"]))
            for executor, extra in runs:
                out = Path(tmp) / f"{size}_{executor}"
                r = run_cli(
                    mesh, out, extra, {**env, "HARNESS_CACHE_DIR": f"{tmp}/cache_{out.name}"}
                )
                faces = int(pd.read_csv(out / "table4.csv")["faces"].iloc[0])
                st = r.pop("stages")
                st = st[["stage", "wall_s", "cpu_s", "cores", "peak_rss_mb"]].copy()
                # the driver's stages follow one another; the Dask tasks' phases run on the
                # workers meanwhile and ``merge`` is inside ``rays_stats``
                nested = st["stage"].str.startswith("task_") | (st["stage"] == "merge")
                startup = r["wall_s"] - st.loc[~nested, "wall_s"].sum()
                st.loc[len(st)] = ["startup", startup, np.nan, np.nan, np.nan]
                st.insert(0, "faces", faces)
                st.insert(0, "executor", executor)
                st.insert(0, "model", Path(mesh).stem)
                st["bytes_per_face"] = (st["peak_rss_mb"] - base_mb) * 2**20 / faces
                stage_rows.append(st)
                row = {"model": Path(mesh).stem, "executor": executor, "faces": faces, **r,
                       "bytes_per_face": (r["peak_rss_mb"] - base_mb) * 2**20 / faces,
                       "base_mb": base_mb}  # fmt: skip
                row.update(tree_shape(Path(tmp) / f"cache_{out.name}"))
                rs = st.set_index("stage")
                row["rays_stats_cores"] = rs.loc["rays_stats", "cores"]
                if executor == "dask":
                    row["identical"] = same_results(Path(tmp) / f"{size}_local", out)
                rows.append(row)
                print(f"{row['model']} [{executor}]: {faces} faces, {r['wall_s']:.1f} s wall, "
                      f"{r['cpu_s']:.1f} CPU-s ({r['cores']:.2f} cores; rays+stats "
                      f"{row['rays_stats_cores']:.2f}), peak {r['peak_rss_mb']:.0f} MB "
                      f"({row['bytes_per_face']:.0f} B/face above base), "
                      f"steal {r['steal_pct']:.0f}%, other processes {r['others_cores']:.2f} cores",
                      flush=True)  # fmt: skip
    return rows, stage_rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.bench_scale")
    ap.add_argument("--models", help="model search path (default: $HARNESS_MODEL_PATH)")
    ap.add_argument("--refined", default="results/models", help="folder of the refined statues")
    ap.add_argument("--sizes", nargs="+", default=["100k", "400k", "1600k"])
    ap.add_argument("--out", default="results/bench_scale", help="output folder")
    ap.add_argument(
        "--executor",
        choices=["local", "dask"],
        default="local",
        help="dask: also run the --dask-sizes on a 2-worker LocalCluster",
    )
    ap.add_argument("--dask-sizes", nargs="+", default=["400k"])  # fmt: skip
    ap.add_argument("--functions", action="store_true",
                    help="only profile the hierarchy and attributes: functions.csv")  # fmt: skip
    ap.add_argument("--kernels", type=int, metavar="D", default=0,
                    help="only profile the kernels of the rays + statistics on D directions: "
                    "kernels.csv")  # fmt: skip
    ap.add_argument("--block", type=int, default=32, help="directions per block (--kernels)")
    args = ap.parse_args(argv)

    from harness.io import atomic_write_csv
    from harness.models import find_model

    if args.models:
        os.environ["HARNESS_MODEL_PATH"] = args.models
    base = find_model(BASE)
    if base is None:
        raise SystemExit(f"{BASE} not found on the model search path")
    refined = Path(args.refined)
    paths = {"100k": base}
    for size, level in (("400k", 1), ("1600k", 2)):
        p = refined / f"happy_buddha_{size}.ply"
        if size in args.sizes and not p.is_file():  # the documented command
            cmd = [sys.executable, "-m", "experiments.refine_model", str(base), "--levels",
                   str(level), "--out", str(refined)]  # fmt: skip
            subprocess.run(cmd, check=True)
        paths[size] = p
    out_root = Path(args.out)
    if args.functions:
        return write_function_profile([str(paths[size]) for size in args.sizes], out_root)
    if args.kernels:
        specs = [str(paths[s]) for s in args.sizes]
        return write_kernel_profile(specs, out_root, args.kernels, args.block)
    rows, stage_rows = run_models(args, paths)
    sb = state_bytes(str(base))
    atomic_write_csv(out_root / "state_bytes.csv", sb)
    print(sb.to_string(index=False))
    frame = pd.DataFrame(rows)
    for _, group in frame.groupby("executor"):
        idx = group.index
        frame.loc[idx, "wall_exponent"] = fit_exponent(group["faces"], group["wall_s"])
        frame.loc[idx, "cpu_exponent"] = fit_exponent(group["faces"], group["cpu_s"])
    stages = pd.concat(stage_rows, ignore_index=True)
    for _, group in stages.groupby(["executor", "stage"]):
        stages.loc[group.index, "cpu_exponent"] = fit_exponent(group["faces"], group["cpu_s"])
    atomic_write_csv(out_root / "bench_scale.csv", frame)
    atomic_write_csv(out_root / "stages.csv", stages)
    print(frame.to_string(index=False))
    print(f"wrote {out_root / 'bench_scale.csv'} and {out_root / 'stages.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
