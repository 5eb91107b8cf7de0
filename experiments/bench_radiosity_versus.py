"""Benchmarks of the face cluster radiosity solver against a plain Monte-Carlo gather, and
its ablation, on a room with a real ~100k-face model.

Run ``HARNESS_MODEL_PATH=/work/shared/models .venv/bin/python -m
experiments.bench_radiosity_versus --versus`` and/or ``--ablation`` (``--scene``;
``--reference`` a reference folder, made once with ``harness reference`` and reused,
computed there if missing). Writes under ``results/bench_radiosity/`` (``--out``):

* ``versus.csv`` and ``versus.png`` (``--versus``): the solver's error-vs-time curve (an
  epsilon list) beside that of the Monte-Carlo gather it is judged against,
  ``reference_solve`` at low sample counts (``--versus-samples`` gather-ray / light-sample
  pairs, seed 7, so it is not the reference's own samples), and the solver at the default
  epsilon with the final ray gather (``--versus-final`` rays/passes per patch), all against
  the saved reference: overall L1 and the statue's object-relative L1, wall and CPU seconds
  side by side in one process, and for each solver row the gather's CPU seconds at its
  overall L1 (``gather_cpu_at_L1``, log-log interpolation between the measured gather
  rows, none outside them) and the ratio (``cpu_ratio_to_gather``), the same per object by
  its own L1 (``cpu_ratio_to_gather_<object>``); the plot's axis is CPU
  seconds; ``reference_noise.csv`` the reference's own noise overall and
  per object. ``--keep-solutions`` also saves every row's per-face radiosity
  (``solutions/NN.npy``, column ``solution``), and ``--rescore DIR`` scores such a run's
  rows again against ``--reference`` (another, quieter one) into ``--out``: the errors
  change, the measured times are the run's.
* Every solver and gather row has its CPU seconds per stage
  (:data:`~experiments.common.SOLVER_STAGES`, :data:`GATHER_STAGES`).
* ``ablation.csv`` (``--ablation``): at the default epsilon (the links refined at it,
  ``link_epsilon``, not at the converged gather's floor), one setting swapped at a time
  for its finer counterpart, with the statue's L1
  and its change against the default: the direct light through links instead of at the
  faces, 4 light samples per patch instead of 16, the noisy links' transfers resampled
  (the default for the links alone), 32 and 64
  visibility samples per link instead of 16 (visibility and kernel nearer converged), the
  larger-projected-area split rule, the exact VPA instead of SUPA in the irradiance vector's
  split of a node's flux (with and without the final ray gather; slow, small scenes), each
  leaf rule (``balance``, ``none``), with ``--ablation-gather m`` the final pair gather,
  and the final ray gather at each of ``--ablation-final`` rays per patch, one and two
  passes, and every link refined to single faces without the final ray gather (to compare
  with the links alone: "face-face links only", on a small scene:
  ``--decimate N`` decimates the statue to about ``N`` faces first, its reference made for
  it) (``--ablation-select WORD..``: only the rows naming a word, and the default).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from experiments.common import (
    MODEL_OBJECT,
    SOLVER_STAGES,
    per_object,
    save_png,
    saved_reference,
    staged,
    variant,
)

OUT = Path("results/bench_radiosity")
SCENE = "configs/scenes/room_buddha.toml"


def reference_noise(scene, B_ref: np.ndarray, noise: np.ndarray, path: Path) -> None:
    """The reference's own noise, overall and per object (object-relative ``noise_L1`` /
    ``noise_L2`` of :func:`~harness.radiosity.compare.breakdown`), to ``path`` (CSV)."""
    from harness.io import atomic_write_csv
    from harness.radiosity.compare import breakdown

    objects = np.array(scene.names, dtype=object)[scene.face_object]
    g = breakdown(B_ref, B_ref, scene.areas, objects, noise)
    g = g[g["scope"] != "quintile"][["scope", "object", "faces", "noise_L1", "noise_L2"]]
    atomic_write_csv(path, g)


FACE_PAIRS_EPSILON = 1e-12
"""Threshold of the ablation's "face-face links only" row: every link whose bounds differ is
refined until both ends are single faces (what stays coarser has equal bounds, e.g. every
sample blocked or both ends facing away)."""
GATHER_STAGES = {
    "cpu_gather_rays": ("harness.radiosity.reference", "gather_hits"),
    "cpu_direct": ("harness.radiosity.reference", "direct_light"),
    "cpu_jacobi": ("harness.radiosity.reference", "jacobi"),
}
"""CPU seconds per stage of the Monte-Carlo gather: its rays, its direct light, its passes."""


def score(scene, B: np.ndarray, B_ref: np.ndarray) -> dict[str, float]:
    """A solution's errors against a reference: overall L1 and :func:`per_object`."""
    from harness.radiosity.compare import compare

    return {"L1": compare(B, B_ref, scene.areas)["L1"], **per_object(scene, B, B_ref)}


def versus(scene_path: str, ref_dir: Path, rays: int, eps: list[float], samples: list[str],
           out: Path, final: list[str], keep: bool = False) -> pd.DataFrame:  # fmt: skip
    """Solver, solver with a final ray gather (``final``: ``rays/passes`` at the default
    epsilon) and low-sample Monte-Carlo gather, error against the saved reference;
    ``keep``: each row's ``B`` saved to ``out/solutions`` (:func:`rescore`)."""
    from harness.io import atomic_write_csv
    from harness.radiosity.reference import reference_solve
    from harness.radiosity.scene import load_scene
    from harness.radiosity.solver import solve
    from harness.radiosity.volume import build_nodes

    scene = load_scene(scene_path)
    B_ref, noise_ref = saved_reference(scene, ref_dir, rays)[:2]
    reference_noise(scene, B_ref, noise_ref, out / "reference_noise.csv")
    nodes, t_nodes, c_nodes = None, 0.0, 0.0
    if eps or final:  # the solver's rows (none: the gather's alone)
        nodes, t_nodes, c_nodes, _ = staged(lambda: build_nodes(scene), {})
        solve(scene, epsilon=0.1, nodes=nodes, max_iter=2)  # warm-up
    if samples:  # the gather's rows (none: the solver's alone)
        reference_solve(scene, rays_per_face=2, light_samples=2, seed=1)  # warm-up
    rows = []

    def row(method, setting, B, timed, extra):
        if keep:
            extra = {**extra, "solution": f"{len(rows):02d}.npy"}
            (out / "solutions").mkdir(exist_ok=True)
            np.save(out / "solutions" / extra["solution"], B)
        rows.append({"method": method, "setting": setting, "seconds": timed[0],
                     "cpu_seconds": timed[1], **score(scene, B, B_ref), **timed[2],
                     **extra})  # fmt: skip
        logging.info("%s", rows[-1])
        atomic_write_csv(out / "versus.csv", pd.DataFrame(rows))

    nodes_t = {"seconds_nodes": t_nodes, "cpu_seconds_nodes": c_nodes}
    for e in eps:
        r, *timed = staged(lambda e=e: solve(scene, epsilon=e, nodes=nodes), SOLVER_STAGES)
        row("solver", f"epsilon={e:g}", r.B, timed,
            {"rays": r.stats["rays"], "links": r.stats["links"],
             "patches": r.stats["patches"], **nodes_t})  # fmt: skip
    for spec in final:
        n, p = (int(x) for x in [*spec.split("/"), "1"][:2])
        r, *timed = staged(lambda n=n, p=p: solve(scene, nodes=nodes, final_rays=n,
                                                  final_passes=p), SOLVER_STAGES)  # fmt: skip
        share = r.stats["seconds_final_rays"] / r.stats["seconds"]
        row("solver + final rays", f"rays={n} passes={p}", r.B, timed,
            {"rays": r.stats["rays"], **nodes_t, "final_share": share})  # fmt: skip
    for pair in samples:
        n, m = (int(x) for x in pair.split("/"))
        r, *timed = staged(
            lambda n=n, m=m: reference_solve(scene, rays_per_face=n, light_samples=m, seed=7),
            GATHER_STAGES,
        )
        row("gather", f"rays={n} light={m}", r.B, timed, {"rays": r.rays})
    df = gather_ratio(pd.DataFrame(rows))
    atomic_write_csv(out / "versus.csv", df)
    plot_versus(df, out / "versus.png")
    return df


def rescore(src: Path, scene_path: str, ref_dir: Path, out: Path) -> pd.DataFrame:
    """The rows of a ``--keep-solutions`` run in ``src`` scored against the reference in
    ``ref_dir`` (:func:`score`, :func:`gather_ratio`), written to ``out`` (``versus.csv``,
    ``versus.png``, ``reference_noise.csv``); times and settings stay the run's."""
    from harness.io import atomic_write_csv
    from harness.radiosity.scene import load_scene

    df = pd.read_csv(src / "versus.csv")
    if "solution" not in df:
        raise SystemExit(f"{src / 'versus.csv'}: no solution column (run with --keep-solutions)")
    scene = load_scene(scene_path)
    if not (ref_dir / "faces.csv").is_file():
        raise SystemExit(f"{ref_dir}: no faces.csv (a reference folder)")
    B_ref, noise_ref = saved_reference(scene, ref_dir, 0)[:2]
    reference_noise(scene, B_ref, noise_ref, out / "reference_noise.csv")
    df = df.drop(columns=[c for c in df if c.startswith(("gather_cpu_at_L1", "cpu_ratio_to"))])
    for i, name in enumerate(df["solution"]):
        for k, v in score(scene, np.load(src / "solutions" / name), B_ref).items():
            df.loc[i, k] = v
    df = gather_ratio(df)
    atomic_write_csv(out / "versus.csv", df)
    plot_versus(df, out / "versus.png")
    return df


def gather_ratio(df: pd.DataFrame) -> pd.DataFrame:
    """Add ``gather_cpu_at_L1`` and ``cpu_ratio_to_gather`` to the non-gather rows, and
    ``gather_cpu_at_L1_<object>`` and ``cpu_ratio_to_gather_<object>`` for each object's
    ``L1_<object>`` column (not its quintiles; an object whose gather L1 is 0, the
    light, gets none).

    The gather's CPU seconds at a row's L1, interpolated linearly in log-log between the
    two measured gather rows whose L1 bracket it (NaN outside the measured range: no
    extrapolation), and the row's CPU seconds over it.
    """
    g = df[df["method"] == "gather"]
    out = df.copy()
    objects = [c[3:] for c in df if c.startswith("L1_") and "_q" not in c]
    for col, tail in [("L1", ""), *((f"L1_{o}", f"_{o}") for o in objects)]:
        gs = g[g[col] > 0].sort_values(col)
        if tail and len(gs) < 2:
            continue
        at = np.full(len(out), np.nan)
        if len(gs) >= 2:
            x, y = np.log(gs[col].to_numpy()), np.log(gs["cpu_seconds"].to_numpy())
            mine = (
                (out["method"] != "gather") & out[col].between(gs[col].min(), gs[col].max())
            ).to_numpy()
            at[mine] = np.exp(np.interp(np.log(out[col].to_numpy()[mine]), x, y))
        out[f"gather_cpu_at_L1{tail}"] = at
        out[f"cpu_ratio_to_gather{tail}"] = out["cpu_seconds"] / at
    return out


def ablation(scene_path: str, ref_dir: Path, rays: int, out: Path, gather: int,
             final: list[int], select: list[str] | None = None,
             decimate: int = 0) -> pd.DataFrame:  # fmt: skip
    """One setting at a time swapped for a finer one at the default epsilon (module doc);
    ``select``: only the variants whose name contains one of these words (and the default);
    ``decimate``: the statue decimated to about that many faces first (0: as is)."""
    from harness.io import atomic_write_csv
    from harness.radiosity.compare import compare
    from harness.radiosity.scene import load_scene
    from harness.radiosity.solver import DEFAULT_EPSILON, solve
    from harness.radiosity.volume import build_nodes

    scene = load_scene(scene_path)
    if decimate:
        scene = variant(scene, int(decimate))
    B_ref, noise_ref = saved_reference(scene, ref_dir, rays)[:2]
    reference_noise(scene, B_ref, noise_ref, out / "reference_noise.csv")
    nodes = build_nodes(scene)
    solve(scene, epsilon=0.1, nodes=nodes, max_iter=2)  # warm-up
    variants = [
        ("default", {}),
        ("no final ray gather (links alone)", {"final_rays": 0}),
        ("direct light through links (thesis)", {"direct_samples": 0}),
        ("4 light samples per patch", {"direct_samples": 4}),
        ("transfer resampling (up to 256 samples)", {"max_samples": 256}),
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
    variants += [(f"final ray gather, {n} rays per patch", {"final_rays": n}) for n in final]
    variants += [(f"final ray gather, {n} rays per patch, 2 passes",
                  {"final_rays": n, "final_passes": 2}) for n in final]  # fmt: skip
    if select:
        variants = [v for v in variants if v[0] == "default" or any(w in v[0] for w in select)]
    rows = []
    for name, kw in variants:
        kw = {"link_epsilon": kw.get("epsilon", DEFAULT_EPSILON), **kw}  # the links at ε
        r, wall, cpu, stages = staged(lambda kw=kw: solve(scene, nodes=nodes, **kw), SOLVER_STAGES)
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

    panels = [("L1", "overall (area-weighted)"), (f"L1_{MODEL_OBJECT}", "statue (object-relative)")]
    panels = [p for p in panels if p[0] in df]
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.5), squeeze=False)
    axes = axes[0]
    for ax, (key, title) in zip(axes, panels, strict=True):
        for method, g in df.groupby("method"):
            g = g.sort_values("cpu_seconds")
            ax.plot(g["cpu_seconds"], g[key], "o-", label=method)
            for _, r in g.iterrows():
                ax.annotate(r["setting"], (r["cpu_seconds"], r[key]), fontsize=6)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("CPU seconds")
        ax.set_ylabel("L1 of luminance vs reference")
        ax.set_title(title)
        ax.legend(fontsize=8)
    save_png(fig, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=SCENE)
    ap.add_argument("--reference", default=str(OUT / "reference"), help="reference folder")
    ap.add_argument("--rays", type=int, default=256, help="reference rays per face (if missing)")
    ap.add_argument("--out", default=str(OUT), help="output folder")
    ap.add_argument("--versus", action="store_true", help="solver vs low-sample gather")
    ap.add_argument("--versus-eps", type=float, nargs="*", default=[1e-3, 3e-4, 1e-4, 3e-5])
    ap.add_argument(
        "--versus-samples", nargs="*", default=["4/2", "8/2", "16/4", "32/8"],
        help="gather rays / light samples per face of the Monte-Carlo gather",
    )  # fmt: skip
    ap.add_argument("--versus-final", nargs="*", default=["16/1", "16/2", "64/2"],
                    help="final ray gather rays/passes, default epsilon, a row each")  # fmt: skip
    ap.add_argument("--keep-solutions", action="store_true",
                    help="versus: save every row's per-face radiosity (for --rescore)")  # fmt: skip
    ap.add_argument("--rescore", metavar="DIR",
                    help="score a --keep-solutions run in DIR against --reference")  # fmt: skip
    ap.add_argument("--ablation", action="store_true", help="one approximation at a time")
    ap.add_argument("--ablation-gather", type=int, default=0, help="final gather pairs (0: skip)")
    ap.add_argument("--ablation-final", type=int, nargs="*", default=[16, 64],
                    help="final ray gather rays per patch, one row each")  # fmt: skip
    ap.add_argument("--ablation-select", nargs="+", help="only variants naming one of these")
    ap.add_argument("--decimate", type=int, default=0,
                    help="ablation: the statue decimated to about N faces")  # fmt: skip
    args = ap.parse_args(argv)
    if not (args.versus or args.ablation or args.rescore):
        ap.error("give --versus and/or --ablation, or --rescore")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    ref_dir, out = Path(args.reference), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.rescore:
        rescore(Path(args.rescore), args.scene, ref_dir, out)
        return 0
    ref_dir.mkdir(parents=True, exist_ok=True)
    if args.versus:
        versus(args.scene, ref_dir, args.rays, args.versus_eps, args.versus_samples, out,
               args.versus_final, args.keep_solutions)  # fmt: skip
    if args.ablation:
        ablation(args.scene, ref_dir, args.rays, out, args.ablation_gather, args.ablation_final,
                 args.ablation_select, args.decimate)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
