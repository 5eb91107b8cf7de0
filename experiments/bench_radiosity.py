"""Benchmark of the face cluster radiosity solver on a room with a real ~100k-face model.

Run ``HARNESS_MODEL_PATH=/work/shared/models .venv/bin/python -m experiments.bench_radiosity``
(``--scene``; ``--reference`` a reference folder, made once with ``harness reference`` and
reused, computed there if missing; ``--eps-L1/--eps-L2/--eps-Linf`` lists; ``--no-sweep``,
``--no-scaling``). Writes under ``results/bench_radiosity/``:

* ``reference.csv``: the reference (:func:`harness.radiosity.reference.reference_solve`) on
  the input faces: seconds, rays, and its own noise in L1 / L2 / L∞.
* ``sweep.csv`` and ``error_vs_time.png``: errors overall (area-weighted) and per object
  (object-relative, :func:`per_object`); for each norm (L1, L2, Linf) and subdivision rule
  (error, area), a sweep of epsilon (each norm its own list: one epsilon means a similar
  accuracy only roughly, and L∞ refines tiny faces, so its list is coarse: at 0.3 one
  iteration made 2.2M links and 77M rays in 213 s): solve seconds
  (hierarchies and attributes are built once beforehand and reported in ``stats.json``;
  numba compilation is excluded by a warm-up solve), links, rays, nodes touched, absorbed /
  emitted power, and the L1 / L2 / L∞ errors against the reference; one curve per setting,
  the reference's time and noise marked.
* ``versus.csv`` and ``versus.png`` (``--versus``): the solver's error-vs-time curve (an
  epsilon list) beside that of the Monte-Carlo gather it is judged against,
  ``reference_solve`` at low sample counts (``--versus-samples`` gather-ray / light-sample
  pairs, seed 7, so it is not the reference's own samples), and the solver at the default
  epsilon with the final ray gather (``--versus-final`` rays/passes per face), all against
  the saved reference: overall L1 and the statue's object-relative L1, wall and CPU seconds
  side by side in one process; ``reference_noise.csv`` the reference's own noise overall and
  per object.
* Every solver and gather row has its CPU seconds per stage (:data:`SOLVER_STAGES`,
  :data:`GATHER_STAGES`).
* ``ablation.csv`` (``--ablation``): at the default epsilon, one setting swapped at a time
  for its finer (or, for transfer resampling, coarser) counterpart, with the statue's L1
  and its change against the default: the direct light through links instead of at the
  faces, 4 light samples per face instead of 16, no transfer resampling, 32 and 64
  visibility samples per link instead of 16 (visibility and kernel nearer converged), the
  larger-projected-area split rule, the exact VPA instead of SUPA in the irradiance vector's
  split of a node's flux (with and without the final ray gather; slow, small scenes), each
  leaf rule (``balance``, ``none``), with ``--ablation-gather m`` the final pair gather,
  and the final ray gather at each of ``--ablation-final`` rays per face, one and two
  passes, and every link refined to single faces without the final ray gather (to compare
  with the links alone: "face-face links only", on a small scene:
  ``--decimate N`` decimates the statue to about ``N`` faces first, its reference made for
  it) (``--ablation-select WORD..``: only the rows naming a word, and the default).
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
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from experiments.common import staged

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


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _reference(scene, ref_dir: Path, rays: int):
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


def reference_noise(scene, B_ref: np.ndarray, noise: np.ndarray, path: Path) -> None:
    """The reference's own noise, overall and per object (object-relative ``noise_L1`` /
    ``noise_L2`` of :func:`~harness.radiosity.compare.breakdown`), to ``path`` (CSV)."""
    from harness.io import atomic_write_csv
    from harness.radiosity.compare import breakdown

    objects = np.array(scene.names, dtype=object)[scene.face_object]
    g = breakdown(B_ref, B_ref, scene.areas, objects, noise)
    g = g[g["scope"] != "quintile"][["scope", "object", "faces", "noise_L1", "noise_L2"]]
    atomic_write_csv(path, g)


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
        B_ref = _reference(base, ref_dir, 256)[0]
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
    B_ref, noise_ref, ref_seconds, ref_rays, ref_n = _reference(scene, ref_dir, rays)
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
                r, _, cpu, stages = _timed(lambda kw=kw: solve(scene, nodes=nodes, **kw))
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


FACE_PAIRS_EPSILON = 1e-12
"""Threshold of the ablation's "face-face links only" row: every link whose bounds differ is
refined until both ends are single faces (what stays coarser has equal bounds, e.g. every
sample blocked or both ends facing away)."""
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
GATHER_STAGES = {
    "cpu_gather_rays": ("harness.radiosity.reference", "gather_hits"),
    "cpu_direct": ("harness.radiosity.reference", "direct_light"),
    "cpu_jacobi": ("harness.radiosity.reference", "jacobi"),
}
"""CPU seconds per stage of the Monte-Carlo gather: its rays, its direct light, its passes."""


def _timed(fn, stages=SOLVER_STAGES):
    """``(result, wall s, CPU s, {stage: CPU s})`` of ``fn()`` (:func:`staged`)."""
    return staged(fn, stages)


def versus(scene_path: str, ref_dir: Path, rays: int, eps: list[float], samples: list[str],
           out: Path, final: list[str]) -> pd.DataFrame:  # fmt: skip
    """Solver, solver with a final ray gather (``final``: ``rays/passes`` at the default
    epsilon) and low-sample Monte-Carlo gather, error against the saved reference."""
    from harness.io import atomic_write_csv
    from harness.radiosity.compare import compare
    from harness.radiosity.reference import reference_solve
    from harness.radiosity.scene import load_scene
    from harness.radiosity.solver import solve
    from harness.radiosity.volume import build_nodes

    scene = load_scene(scene_path)
    B_ref, noise_ref = _reference(scene, ref_dir, rays)[:2]
    reference_noise(scene, B_ref, noise_ref, out / "reference_noise.csv")
    nodes, t_nodes, c_nodes = None, 0.0, 0.0
    if eps or final:  # the solver's rows (none: the gather's alone)
        nodes, t_nodes, c_nodes, _ = _timed(lambda: build_nodes(scene), {})
        solve(scene, epsilon=0.1, nodes=nodes, max_iter=2)  # warm-up
    reference_solve(scene, rays_per_face=2, light_samples=2, seed=1)  # warm-up
    rows = []

    def row(method, setting, B, timed, extra):
        per = per_object(scene, B, B_ref)
        rows.append({"method": method, "setting": setting, "seconds": timed[0],
                     "cpu_seconds": timed[1], "L1": compare(B, B_ref, scene.areas)["L1"], **per,
                     **timed[2], **extra})  # fmt: skip
        logging.info("%s", rows[-1])
        atomic_write_csv(out / "versus.csv", pd.DataFrame(rows))

    nodes_t = {"seconds_nodes": t_nodes, "cpu_seconds_nodes": c_nodes}
    for e in eps:
        r, *timed = _timed(lambda e=e: solve(scene, epsilon=e, nodes=nodes))
        row("solver", f"epsilon={e:g}", r.B, timed, {"rays": r.stats["rays"], **nodes_t})
    for spec in final:
        n, p = (int(x) for x in [*spec.split("/"), "1"][:2])
        r, *timed = _timed(lambda n=n, p=p: solve(scene, nodes=nodes, final_rays=n,
                                                  final_passes=p))  # fmt: skip
        share = r.stats["seconds_final_rays"] / r.stats["seconds"]
        row("solver + final rays", f"rays={n} passes={p}", r.B, timed,
            {"rays": r.stats["rays"], **nodes_t, "final_share": share})  # fmt: skip
    for pair in samples:
        n, m = (int(x) for x in pair.split("/"))
        r, *timed = _timed(
            lambda n=n, m=m: reference_solve(scene, rays_per_face=n, light_samples=m, seed=7),
            GATHER_STAGES,
        )
        row("gather", f"rays={n} light={m}", r.B, timed, {"rays": r.rays})
    df = pd.DataFrame(rows)
    plot_versus(df, out / "versus.png")
    return df


def ablation(scene_path: str, ref_dir: Path, rays: int, out: Path, gather: int,
             final: list[int], select: list[str] | None = None,
             decimate: int = 0) -> pd.DataFrame:  # fmt: skip
    """One setting at a time swapped for a finer one at the default epsilon (module doc);
    ``select``: only the variants whose name contains one of these words (and the default);
    ``decimate``: the statue decimated to about that many faces first (0: as is)."""
    from harness.io import atomic_write_csv
    from harness.radiosity.compare import compare
    from harness.radiosity.scene import load_scene
    from harness.radiosity.solver import solve
    from harness.radiosity.volume import build_nodes

    scene = load_scene(scene_path)
    if decimate:
        scene = variant(scene, int(decimate))
    B_ref, noise_ref = _reference(scene, ref_dir, rays)[:2]
    reference_noise(scene, B_ref, noise_ref, out / "reference_noise.csv")
    nodes = build_nodes(scene)
    solve(scene, epsilon=0.1, nodes=nodes, max_iter=2)  # warm-up
    variants = [
        ("default", {}),
        ("no final ray gather (links alone)", {"final_rays": 0}),
        ("direct light through links (thesis)", {"direct_samples": 0}),
        ("4 light samples per face", {"direct_samples": 4}),
        ("no transfer resampling", {"max_samples": 16}),
        ("32 visibility samples per link", {"visibility_rays": 32}),
        ("64 visibility samples per link", {"visibility_rays": 64}),
        ("split by larger projected area", {"subdivide": "area"}),
        ("exact VPA in the irradiance vector", {"split_vpa": "exact"}),
        (
            "exact VPA in the irradiance vector, links alone",
            {"split_vpa": "exact", "final_rays": 0},
        ),
        ("leaf rule balance", {"leaf": "balance"}),
        ("leaf rule none", {"leaf": "none"}),
        ("face-face links only (links alone)", {"epsilon": FACE_PAIRS_EPSILON, "final_rays": 0}),
    ]
    if gather > 0:
        variants.append((f"final gather, {gather} pairs", {"gather_samples": gather}))
    variants += [(f"final ray gather, {n} rays per face", {"final_rays": n}) for n in final]
    variants += [(f"final ray gather, {n} rays per face, 2 passes",
                  {"final_rays": n, "final_passes": 2}) for n in final]  # fmt: skip
    if select:
        variants = [v for v in variants if v[0] == "default" or any(w in v[0] for w in select)]
    rows = []
    for name, kw in variants:
        r, wall, cpu, stages = _timed(lambda kw=kw: solve(scene, nodes=nodes, **kw))
        per = per_object(scene, r.B, B_ref)
        rows.append({"variant": name, "seconds": wall, "cpu_seconds": cpu,
                     "links": r.stats["links"], "L1": compare(r.B, B_ref, scene.areas)["L1"],
                     **per, **stages})  # fmt: skip
        logging.info("%s", rows[-1])
    df = pd.DataFrame(rows)
    key = f"L1_{MODEL_OBJECT}"
    df["statue_change"] = df[key] - df[key].iloc[0]
    atomic_write_csv(out / "ablation.csv", df)
    return df


def plot_versus(df: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from harness.io import atomic_path

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    panels = [("L1", "overall (area-weighted)"), (f"L1_{MODEL_OBJECT}", "statue (object-relative)")]
    for ax, (key, title) in zip(axes, panels, strict=True):
        for method, g in df.groupby("method"):
            g = g.sort_values("seconds")
            ax.plot(g["seconds"], g[key], "o-", label=method)
            for _, r in g.iterrows():
                ax.annotate(r["setting"], (r["seconds"], r[key]), fontsize=6)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall seconds")
        ax.set_ylabel("L1 of luminance vs reference")
        ax.set_title(title)
        ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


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
    ap.add_argument("--versus", action="store_true", help="solver vs low-sample gather")
    ap.add_argument("--versus-eps", type=float, nargs="*", default=[1e-3, 3e-4, 1e-4, 3e-5])
    ap.add_argument(
        "--versus-samples", nargs="*", default=["4/2", "8/2", "16/4", "32/8"],
        help="gather rays / light samples per face of the Monte-Carlo gather",
    )  # fmt: skip
    ap.add_argument("--ablation", action="store_true", help="one approximation at a time")
    ap.add_argument("--ablation-gather", type=int, default=0, help="final gather pairs (0: skip)")
    ap.add_argument("--ablation-final", type=int, nargs="*", default=[16, 64],
                    help="final ray gather rays per face, one row each")  # fmt: skip
    ap.add_argument("--ablation-select", nargs="+", help="only variants naming one of these")
    ap.add_argument("--decimate", type=int, default=0,
                    help="ablation: the statue decimated to about N faces")  # fmt: skip
    ap.add_argument("--versus-final", nargs="*", default=["16/1", "16/2", "64/2"],
                    help="final ray gather rays/passes, default epsilon, a row each")  # fmt: skip
    ap.add_argument("--one", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    ref_dir = Path(args.reference)
    if args.one:
        print(json.dumps(one_size(args.scene, args.one, args.scaling_eps, ref_dir)))
        return 0
    OUT.mkdir(parents=True, exist_ok=True)
    ref_dir.mkdir(parents=True, exist_ok=True)
    if args.versus:
        versus(args.scene, ref_dir, args.rays, args.versus_eps, args.versus_samples, OUT,
               args.versus_final)  # fmt: skip
    if args.ablation:
        ablation(args.scene, ref_dir, args.rays, OUT, args.ablation_gather, args.ablation_final,
                 args.ablation_select, args.decimate)  # fmt: skip
    if args.versus or args.ablation:
        return 0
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
