"""Benchmark of the face cluster radiosity solver on a room with a real ~100k-face model.

Run ``HARNESS_MODEL_PATH=/work/shared/models .venv/bin/python -m experiments.bench_radiosity``
(``--scene``; ``--reference`` a reference folder, made once with ``harness reference`` and
reused, computed there if missing; ``--eps-L1/--eps-L2/--eps-Linf`` lists; ``--no-sweep``,
``--no-scaling``; the solver against a Monte-Carlo gather and the ablation:
:mod:`experiments.bench_radiosity_versus`). Writes under ``results/bench_radiosity/``:

* ``reference.csv``: the reference (:func:`harness.radiosity.reference.reference_solve`) on
  the input faces: seconds, rays, and its own noise in L1 / L2 / L∞.
* ``sweep.csv`` and ``error_vs_time.png``: errors overall (area-weighted) and per object
  (object-relative, :func:`~experiments.common.per_object`); for each norm (L1, L2, Linf)
  and subdivision rule (error, area), a sweep of epsilon (each norm its own list: one
  epsilon means a similar accuracy only roughly, and L∞ refines tiny faces, so its list is
  coarse: at 0.3 one iteration made 2.2M links and 77M rays in 213 s): solve seconds
  (hierarchies and attributes are built once beforehand and reported in ``stats.json``;
  numba compilation is excluded by a warm-up solve), links, rays, nodes touched, absorbed /
  emitted power, and the L1 / L2 / L∞ errors against the reference; one curve per setting,
  the reference's time and noise marked.
* ``scaling.csv``: the same scene with the model decimated (fast-simplification) to ~10k
  faces, as is (~100k), and midpoint-subdivided twice (~1.6M), each in a fresh process:
  hierarchy/attribute seconds, solve seconds at a fixed epsilon (the solver's default),
  nodes touched, peak resident memory, the L1 error at that epsilon and the fitted
  exponent of solve time against face count. The error is against the 100k reference
  for 100k and for 1.6M (flat subdivision keeps the surface: the children's
  area-weighted mean radiosity is compared with their parent face's), and against a
  reference made in the process for 10k (another surface).
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from experiments.common import (
    MODEL_OBJECT,
    SOLVER_STAGES,
    peak_mb,
    per_object,
    save_png,
    saved_reference,
    staged,
    variant,
)

OUT = Path("results/bench_radiosity")
SCENE = "configs/scenes/room_buddha.toml"


def one_size(scene_path: str, size: str, eps: float, ref_dir: Path) -> dict:
    """Solve one scaling variant (called in a fresh process)."""
    from harness.radiosity.compare import compare
    from harness.radiosity.reference import reference_solve
    from harness.radiosity.scene import load_scene
    from harness.radiosity.solver import solve
    from harness.radiosity.volume import build_nodes

    base = load_scene(scene_path)
    scene = variant(base, size)
    t0 = time.perf_counter()
    nodes = build_nodes(scene)
    t_nodes = time.perf_counter() - t0
    solve(scene, epsilon=0.1, nodes=nodes, max_iter=2)  # warm-up (numba, ray scene)
    r = solve(scene, epsilon=eps, nodes=nodes)
    if size == "10k":
        ref = reference_solve(scene, rays_per_face=256, seed=0)
        err = compare(r.B, ref.B, scene.areas)
    else:
        B_ref = saved_reference(base, ref_dir, 256)[0]
        B = r.B
        if size == "1.6M":  # children of base face i are the faces i (mod model faces)
            k = base.names.index(MODEL_OBJECT)
            lo, hi = base.object_ranges[k]
            slo, shi = scene.object_ranges[k]
            parent = lo + (np.arange(shi - slo) % (hi - lo))
            a = scene.areas[slo:shi]
            sums = np.zeros((hi - lo, 3))
            np.add.at(sums, parent - lo, a[:, None] * r.B[slo:shi])
            area = np.bincount(parent - lo, weights=a, minlength=hi - lo)
            B = np.concatenate([r.B[:slo], sums / area[:, None], r.B[shi:]])
        err = compare(B, B_ref, base.areas)
    return {
        "size": size,
        "faces": scene.n_faces,
        "model_faces": int(next(o for o in scene.objects if o.name == MODEL_OBJECT).mesh.n_faces),
        "nodes": nodes.n_nodes,
        "seconds_hierarchy": nodes.seconds_hierarchy,
        "seconds_attributes": nodes.seconds_attributes,
        "seconds_nodes": t_nodes,
        "epsilon": eps,
        "seconds_solve": r.stats["seconds"],
        "nodes_touched": r.stats["nodes_touched"],
        "links": r.stats["links"],
        "rays": r.stats["rays"],
        "absorbed_over_emitted": r.stats["absorbed"][1] / r.stats["emitted"][1],
        "L1": err["L1"],
        "peak_rss_mb": peak_mb(),
    }


def sweep(scene_path: str, ref_dir: Path, rays: int, eps: dict[str, list[float]], out: Path):
    from harness.io import atomic_write_csv, atomic_write_json
    from harness.radiosity.compare import compare
    from harness.radiosity.scene import load_scene
    from harness.radiosity.solver import solve
    from harness.radiosity.volume import build_nodes

    scene = load_scene(scene_path)
    B_ref, noise_ref, ref_seconds, ref_rays, ref_n = saved_reference(scene, ref_dir, rays)
    nodes = build_nodes(scene)
    solve(scene, epsilon=0.1, nodes=nodes, max_iter=2)  # warm-up
    noise = compare(B_ref, B_ref, scene.areas, noise_ref)
    atomic_write_csv(
        out / "reference.csv",
        pd.DataFrame(
            [
                {
                    "faces": scene.n_faces,
                    "reference": str(ref_dir),
                    "rays_per_face": ref_n,
                    "rays": ref_rays,
                    "seconds": ref_seconds,
                    **{f"noise_{k}": noise[f"noise_{k}"] for k in ("L1", "L2", "Linf")},
                }
            ]
        ),
    )
    rows = []
    for norm in ("L1", "L2", "Linf"):
        for rule in ("error", "area"):
            for e in eps[norm]:
                kw = {"norm": norm, "epsilon": e, "subdivide": rule}
                r, _, cpu, stages = staged(
                    lambda kw=kw: solve(scene, nodes=nodes, **kw), SOLVER_STAGES
                )
                err = compare(r.B, B_ref, scene.areas)
                per = per_object(scene, r.B, B_ref)
                rows.append(
                    {
                        "norm": norm,
                        "subdivide": rule,
                        "epsilon": e,
                        "seconds": r.stats["seconds"],
                        "cpu_seconds": cpu,
                        **stages,
                        "links": r.stats["links"],
                        "rays": r.stats["rays"],
                        "nodes_touched": r.stats["nodes_touched"],
                        "nodes": r.stats["nodes"],
                        "iterations": r.stats["iterations"],
                        "absorbed_over_emitted": r.stats["absorbed"][1] / r.stats["emitted"][1],
                        "L1": err["L1"],
                        "L2": err["L2"],
                        "Linf": err["Linf"],
                        **per,
                    }
                )
                logging.info("%s", rows[-1])
                atomic_write_csv(out / "sweep.csv", pd.DataFrame(rows))
    df = pd.DataFrame(rows)
    atomic_write_json(
        out / "stats.json",
        {
            "faces": scene.n_faces,
            "nodes": nodes.n_nodes,
            "seconds_hierarchy": nodes.seconds_hierarchy,
            "seconds_attributes": nodes.seconds_attributes,
        },
    )
    plot(df, ref_seconds, noise["noise_L1"], out / "error_vs_time.png")


def plot(df: pd.DataFrame, ref_seconds: float, ref_noise: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    for (norm, rule), g in df.groupby(["norm", "subdivide"]):
        g = g.sort_values("seconds")
        ax.plot(g["seconds"], g["L1"], "o-", label=f"{norm}, split by {rule}")
    ax.axvline(ref_seconds, color="k", ls="--", label=f"reference time {ref_seconds:.0f} s")
    ax.axhline(ref_noise, color="grey", ls=":", label=f"reference noise (L1) {ref_noise:.3f}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("solve seconds")
    ax.set_ylabel("L1 error vs reference (relative, luminance)")
    ax.legend(fontsize=8)
    save_png(fig, path)


def main(argv: list[str] | None = None) -> int:
    from harness.radiosity.solver import DEFAULT_EPSILON

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=SCENE)
    ap.add_argument("--reference", default=str(OUT / "reference"), help="reference folder")
    ap.add_argument("--rays", type=int, default=256, help="reference rays per face (if missing)")
    ap.add_argument("--eps-L1", type=float, nargs="+", default=[1e-3, 3e-4, 1e-4, 3e-5])
    ap.add_argument("--eps-L2", type=float, nargs="+", default=[3e-2, 1e-2, 3e-3])
    ap.add_argument("--eps-Linf", type=float, nargs="+", default=[3.0, 2.0, 1.0])
    ap.add_argument("--scaling-eps", type=float, default=DEFAULT_EPSILON)
    ap.add_argument("--no-sweep", action="store_true")
    ap.add_argument("--no-scaling", action="store_true")
    ap.add_argument("--sizes", nargs="+", default=["10k", "100k", "1.6M"])
    ap.add_argument("--one", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    ref_dir = Path(args.reference)
    if args.one:
        print(json.dumps(one_size(args.scene, args.one, args.scaling_eps, ref_dir)))
        return 0
    OUT.mkdir(parents=True, exist_ok=True)
    ref_dir.mkdir(parents=True, exist_ok=True)
    if not args.no_sweep:
        eps = {"L1": args.eps_L1, "L2": args.eps_L2, "Linf": args.eps_Linf}
        sweep(args.scene, ref_dir, args.rays, eps, OUT)
    if not args.no_scaling:
        from harness.io import atomic_write_csv

        rows = []
        for size in args.sizes:
            cmd = [sys.executable, "-m", "experiments.bench_radiosity", "--scene", args.scene]
            cmd += ["--one", size, "--scaling-eps", str(args.scaling_eps)]
            cmd += ["--reference", str(ref_dir)]
            res = subprocess.run(cmd, capture_output=True, text=True, check=True)
            rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
            logging.info("%s", rows[-1])
        df = pd.DataFrame(rows)
        if len(df) > 1:
            slope = np.polyfit(np.log(df["faces"]), np.log(df["seconds_solve"]), 1)[0]
            df["exponent_solve_vs_faces"] = slope
        atomic_write_csv(OUT / "scaling.csv", df)
    return 0


if __name__ == "__main__":
    sys.exit(main())
