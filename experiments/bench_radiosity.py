"""Benchmark of the face cluster radiosity solver on a room with a real ~100k-face model.

Run ``HARNESS_MODEL_PATH=/work/shared/models .venv/bin/python -m experiments.bench_radiosity``
(``--scene``, ``--rays`` for the reference, ``--eps`` list, ``--no-scaling``). Writes under
``results/bench_radiosity/``:

* ``reference.csv``: the reference solve (:func:`harness.radiosity.reference.reference_solve`)
  on the input faces: seconds, rays, and its own noise in L1 / L2 / L∞.
* ``sweep.csv`` and ``error_vs_time.png``: for each norm (L1, L2, Linf) and subdivision rule
  (error, area), a sweep of epsilon: solve seconds (hierarchies and attributes are built
  once beforehand and reported in ``stats.json``; numba compilation is excluded by a
  warm-up solve), links, rays, nodes touched, and the L1 / L2 / L∞ errors against the
  reference; one curve per setting, the reference's time and noise marked.
* ``scaling.csv``: the same scene with the model decimated (fast-simplification) to ~10k
  faces, as is (~100k), and midpoint-subdivided twice (~1.6M), each in a fresh process:
  hierarchy/attribute seconds, solve seconds at a fixed epsilon, nodes touched, peak
  resident memory, and the fitted exponent of solve time against face count.
"""

from __future__ import annotations

import argparse
import json
import logging
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

OUT = Path("results/bench_radiosity")
SCENE = "configs/scenes/room_buddha.toml"
MODEL_OBJECT = "buddha"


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


def midpoint_subdivide(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One 1-to-4 midpoint subdivision (flat: the surface is unchanged)."""
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, inv = np.unique(e, axis=0, return_inverse=True)
    mid = v[uniq].mean(axis=1)
    m = inv.ravel().reshape(3, -1).T + len(v)
    a, b, c = f.T
    ab, bc, ca = m.T
    faces = np.concatenate(
        [np.stack(x, 1) for x in ([a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca])]
    )
    return np.concatenate([v, mid]), faces


def variant(scene, size: str):
    """The scene with its model at ~10k (decimated), ~100k (as is) or ~1.6M (subdivided)."""
    o = next(o for o in scene.objects if o.name == MODEL_OBJECT)
    v, f = o.mesh.vertices, o.mesh.faces
    if size == "10k":
        import fast_simplification

        v, f = fast_simplification.simplify(v, f, target_reduction=0.9)
    elif size == "1.6M":
        for _ in range(2):
            v, f = midpoint_subdivide(v, f)
    return _scene_with(scene, MODEL_OBJECT, np.asarray(v, np.float64), np.asarray(f, np.int64))


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def one_size(scene_path: str, size: str, eps: float) -> dict:
    """Solve one scaling variant (called in a fresh process)."""
    from harness.radiosity.scene import load_scene
    from harness.radiosity.solver import solve
    from harness.radiosity.volume import build_nodes

    scene = variant(load_scene(scene_path), size)
    t0 = time.perf_counter()
    nodes = build_nodes(scene)
    t_nodes = time.perf_counter() - t0
    solve(scene, epsilon=0.1, nodes=nodes, max_iter=2)  # warm-up (numba, ray scene)
    r = solve(scene, epsilon=eps, nodes=nodes)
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
        "peak_rss_mb": peak_mb(),
    }


def sweep(scene_path: str, rays: int, eps_list: list[float], out: Path) -> None:
    from harness.io import atomic_write_csv, atomic_write_json
    from harness.radiosity.compare import compare
    from harness.radiosity.reference import reference_solve
    from harness.radiosity.scene import load_scene
    from harness.radiosity.solver import solve
    from harness.radiosity.volume import build_nodes

    scene = load_scene(scene_path)
    nodes = build_nodes(scene)
    solve(scene, epsilon=0.1, nodes=nodes, max_iter=2)  # warm-up
    ref = reference_solve(scene, rays_per_face=rays, seed=0)
    noise = compare(ref.B, ref.B, scene.areas, ref.noise)
    atomic_write_csv(
        out / "reference.csv",
        pd.DataFrame(
            [
                {
                    "faces": scene.n_faces,
                    "rays_per_face": rays,
                    "rays": ref.rays,
                    "seconds": ref.seconds,
                    **{f"noise_{k}": noise[f"noise_{k}"] for k in ("L1", "L2", "Linf")},
                }
            ]
        ),
    )
    rows = []
    for norm in ("L1", "L2", "Linf"):
        for rule in ("error", "area"):
            for eps in eps_list:
                r = solve(scene, norm=norm, epsilon=eps, subdivide=rule, nodes=nodes)
                err = compare(r.B, ref.B, scene.areas)
                rows.append(
                    {
                        "norm": norm,
                        "subdivide": rule,
                        "epsilon": eps,
                        "seconds": r.stats["seconds"],
                        "links": r.stats["links"],
                        "rays": r.stats["rays"],
                        "nodes_touched": r.stats["nodes_touched"],
                        "nodes": r.stats["nodes"],
                        "iterations": r.stats["iterations"],
                        "L1": err["L1"],
                        "L2": err["L2"],
                        "Linf": err["Linf"],
                    }
                )
                logging.info("%s", rows[-1])
    df = pd.DataFrame(rows)
    atomic_write_csv(out / "sweep.csv", df)
    atomic_write_json(
        out / "stats.json",
        {
            "faces": scene.n_faces,
            "nodes": nodes.n_nodes,
            "seconds_hierarchy": nodes.seconds_hierarchy,
            "seconds_attributes": nodes.seconds_attributes,
        },
    )
    plot(df, ref.seconds, noise["noise_L1"], out / "error_vs_time.png")


def plot(df: pd.DataFrame, ref_seconds: float, ref_noise: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from harness.io import atomic_path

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
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=SCENE)
    ap.add_argument("--rays", type=int, default=256, help="reference rays per face")
    ap.add_argument("--eps", type=float, nargs="+", default=[3e-2, 1e-2, 3e-3, 1e-3, 3e-4])
    ap.add_argument("--scaling-eps", type=float, default=1e-3)
    ap.add_argument("--no-sweep", action="store_true")
    ap.add_argument("--no-scaling", action="store_true")
    ap.add_argument("--sizes", nargs="+", default=["10k", "100k", "1.6M"])
    ap.add_argument("--one", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.one:
        print(json.dumps(one_size(args.scene, args.one, args.scaling_eps)))
        return 0
    OUT.mkdir(parents=True, exist_ok=True)
    if not args.no_sweep:
        sweep(args.scene, args.rays, args.eps, OUT)
    if not args.no_scaling:
        from harness.io import atomic_write_csv

        rows = []
        for size in args.sizes:
            cmd = [sys.executable, "-m", "experiments.bench_radiosity", "--scene", args.scene]
            cmd += ["--one", size, "--scaling-eps", str(args.scaling_eps)]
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
