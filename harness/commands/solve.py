"""``harness solve``, ``harness reference`` and ``harness compare``: radiosity end to end.

* ``solve SCENE.toml`` — the face cluster solver (:func:`harness.radiosity.solver.solve`);
  writes ``faces.csv``, ``solve.csv`` (one row per iteration), ``summary.json``, a PLY
  per object and ``render.png``.
* ``reference SCENE.toml`` — Monte-Carlo reference on the input faces
  (:func:`harness.radiosity.reference.reference_solve`); ``faces.csv`` with noise
  columns, ``reference.csv`` (one summary row), PLYs, ``render.png``.
* ``compare SOLUTION_DIR REFERENCE_DIR`` — L1 / L2 / L∞ errors (see
  :mod:`harness.radiosity.compare`), printed and written as CSV and JSON, and the
  object-relative errors per object and brightness quintile
  (:func:`~harness.radiosity.compare.breakdown`) as ``<out>_objects.csv``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from harness.commands import nonneg_float, nonneg_int, positive_float, positive_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("solve", help="face cluster radiosity solve of a scene file")
    p.add_argument("scene", metavar="SCENE", help="scene file (configs/scenes/*.toml)")
    p.add_argument("--norm", choices=["L1", "L2", "Linf"], default="L1", help="refinement norm")
    p.add_argument(
        "--epsilon", type=positive_float, help="refinement threshold (default: the solver's)"
    )
    p.add_argument(
        "--final-rays",
        type=nonneg_int,
        help="pilot cosine rays per gather patch of the final gather from the solution, "
        "three times as many again where the error is (0: none; default: set by the "
        "epsilon, 16 at the default)",
    )
    p.add_argument(
        "--direct-samples",
        type=nonneg_int,
        help="light samples per gather patch of the direct light, more on large patches "
        "(0: through links; default: set by the epsilon, 16 at the default)",
    )
    p.add_argument(
        "--final-passes",
        type=nonneg_int,
        help="passes of the final gather on its rays (0: until converged, the default)",
    )
    p.add_argument(
        "--patch-size",
        type=nonneg_float,
        help="largest gather patch diagonal, fraction of the scene's (0: per face; "
        "default: set by the epsilon, 0.02 at the default)",
    )
    p.add_argument(
        "--patch-cone",
        type=nonneg_float,
        help="largest angle (degrees) of a gather patch's normals to its mean normal "
        "(default: set by the epsilon, 15 at the default)",
    )
    p.add_argument("--out", help="output folder (default: results/solve/<scene name>)")
    _common(p)
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("reference", help="Monte-Carlo reference radiosity on the input faces")
    p.add_argument("scene", metavar="SCENE", help="scene file (configs/scenes/*.toml)")
    p.add_argument(
        "--rays", type=positive_int, default=256, help="gather rays per face (default 256)"
    )
    p.add_argument(
        "--light-samples",
        type=nonneg_int,
        default=64,
        help="direct-light samples per face (default 64)",
    )
    p.add_argument(
        "--area-boost",
        type=positive_int,
        default=16,
        help="max sample multiplier of large faces (16)",
    )
    p.add_argument("--seed", type=nonneg_int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--tol", type=positive_float, default=1e-6, help="Jacobi tolerance (default 1e-6)"
    )
    p.add_argument("--out", help="output folder (default: results/reference/<scene name>)")
    _common(p)
    p.set_defaults(func=cmd_reference)

    p = sub.add_parser("compare", help="errors of a solution against a reference (faces.csv)")
    p.add_argument("solution", metavar="SOLUTION_DIR")
    p.add_argument("reference", metavar="REFERENCE_DIR")
    p.add_argument("--out", help="CSV file (a .json beside it); default SOLUTION_DIR/compare.csv")
    p.set_defaults(func=cmd_compare)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--models", help="model search path (default: $HARNESS_MODEL_PATH or ./models)")
    p.add_argument(
        "--threads", type=positive_int, default=2, help="ray-tracing threads (default 2)"
    )
    p.add_argument("--no-image", action="store_true", help="skip render.png")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress display")


def _load(args: argparse.Namespace):
    from harness.models import use_models
    from harness.radiosity.scene import load_scene

    with use_models(args.models):
        scene = load_scene(args.scene)
    print(f"{args.scene}: {len(scene.objects)} objects, {scene.n_faces} faces")
    return scene


def cmd_solve(args: argparse.Namespace) -> int:
    from harness.io import check_output_dir, output_folder
    from harness.radiosity import solver
    from harness.stages import Stages

    out = check_output_dir(args.out or Path("results/solve") / Path(args.scene).stem)
    scene = _load(args)
    kwargs = {"norm": args.norm}
    for key in (
        "epsilon", "final_rays", "final_passes", "direct_samples", "patch_size", "patch_cone",
    ):  # fmt: skip
        if getattr(args, key) is not None:
            kwargs[key] = getattr(args, key)
    stages = Stages(progress=not args.quiet)
    with stages.stage(f"{args.scene}: solving"):
        result = solver.solve(scene, threads=args.threads, **kwargs)
    _check_finite(result.B, args.scene)
    with output_folder(out) as stage, stages.stage(f"writing {out}"):
        _write_solve(stage, args, scene, result)
    st = result.stats
    print(
        f"solve: {st['iterations']} iterations, {st['links']} links, {st['rays']} rays, "
        f"{st['seconds']:.1f} s; wrote {out}"
    )
    return 0


def _check_finite(B, scene: str) -> None:
    """Refuse a radiosity that overflowed (emission too large for float64)."""
    import numpy as np

    from harness.errors import HarnessError

    if not np.isfinite(B).all():
        raise HarnessError(
            f"{scene}: key 'emission': the radiosity overflows float64 (emission too large)"
        )


def _write_solve(out: Path, args: argparse.Namespace, scene, result) -> None:
    """faces.csv, PLYs, render.png, solve.csv and summary.json of a solve into ``out``."""
    from harness.io import atomic_write_csv, atomic_write_json
    from harness.radiosity.output import write_outputs

    write_outputs(out, scene, result.B, image=not args.no_image, threads=args.threads)
    atomic_write_csv(out / "solve.csv", result.history)
    st = result.stats
    # whole-solve totals (solve.csv has the per-iteration counts)
    keys = ("norm", "epsilon", "subdivide", "leaf", "visibility_rays", "faces", "nodes",
            "nodes_touched", "links", "links_made", "rays", "iterations", "converged",
            "direct_samples", "final_rays", "final_passes", "final_passes_made",
            "patch_size", "patch_cone", "patches",
            "seconds_nodes", "seconds", "emitted", "absorbed")  # fmt: skip
    summary = {"scene": str(args.scene), **{k: st[k] for k in keys}}
    atomic_write_json(out / "summary.json", summary)


def cmd_reference(args: argparse.Namespace) -> int:
    import numpy as np
    import pandas as pd

    from harness.errors import HarnessError
    from harness.io import atomic_write_csv, check_output_dir, output_folder
    from harness.radiosity.output import write_outputs
    from harness.radiosity.reference import reference_solve
    from harness.stages import Stages

    if args.rays < 2:
        raise HarnessError(f"--rays: need at least 2 rays per face, got {args.rays}")
    if args.light_samples < 0 or args.light_samples == 1:
        raise HarnessError(f"--light-samples: need 0 or at least 2, got {args.light_samples}")
    if args.area_boost < 1:
        raise HarnessError(f"--area-boost: need at least 1, got {args.area_boost}")
    out = check_output_dir(args.out or Path("results/reference") / Path(args.scene).stem)
    scene = _load(args)
    stages = Stages(progress=not args.quiet)
    with stages.stage(f"{args.scene}: reference"):
        r = reference_solve(
            scene,
            args.rays,
            args.seed,
            args.tol,
            threads=args.threads,
            light_samples=args.light_samples,
            area_boost=args.area_boost,
        )
    _check_finite(r.B, args.scene)
    w = scene.areas / scene.areas.sum()
    row = {
        "scene": str(args.scene),
        "faces": scene.n_faces,
        "rays_per_face": args.rays,
        "light_samples": args.light_samples,
        "area_boost": args.area_boost,
        "seed": args.seed,
        "rays": r.rays,
        "iterations": r.iterations,
        "converged": r.converged,
        "change": r.change,
        "seconds": r.seconds,
        **{f"mean_B_{c}": float(v) for c, v in zip("rgb", w @ r.B, strict=True)},
        **{f"mean_noise_{c}": float(v) for c, v in zip("rgb", w @ r.noise, strict=True)},
        "escaped_fraction": float(np.mean(r.hits == -1)),
        "back_fraction": float(np.mean(r.hits == -2)),
    }
    with output_folder(out) as stage, stages.stage(f"writing {out}"):
        write_outputs(stage, scene, r.B, r.noise, image=not args.no_image, threads=args.threads)
        atomic_write_csv(stage / "reference.csv", pd.DataFrame([row]))
    print(
        f"reference: {r.rays} rays, {r.iterations} iterations "
        f"({'converged' if r.converged else 'NOT converged'}), {r.seconds:.1f} s; wrote {out}"
    )
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    import logging

    from harness.api import compare
    from harness.io import atomic_write_csv, atomic_write_json, check_output_file
    from harness.radiosity.output import faces_csv_path

    out = Path(args.out) if args.out else faces_csv_path(args.solution).parent / "compare.csv"
    if out.is_dir():
        out = out / "compare.csv"
    per_object = out.with_name(out.stem + "_objects.csv")
    for path in (out, out.with_suffix(".json"), per_object):
        check_output_file(path, "--out")
    c = compare(args.solution, args.reference)
    for ch in ("r", "g", "b"):
        if not c.result[f"mean_ref_{ch}"] > 0:
            logging.getLogger(__name__).warning(
                "%s: channel %s is 0 in the reference: its relative errors are undefined (empty)",
                args.reference,
                ch,
            )
    print(c.table.to_string(index=False, float_format=lambda x: f"{x:.4g}"))
    shown = ["scope", "object", "quintile", "faces", "bias", "L1", "L2", "Linf"]
    shown += [col for col in ("noise_L1",) if col in c.groups.columns]
    print("luminance, relative to each group's mean (quintile 1 = darkest fifth by area):")
    print(c.groups[shown].to_string(index=False, float_format=lambda x: f"{x:.4g}"))
    atomic_write_csv(out, c.table)
    atomic_write_csv(per_object, c.groups)
    atomic_write_json(out.with_suffix(".json"), c.result)
    print(f"wrote {out}, {per_object} and {out.with_suffix('.json')}")
    return 0
