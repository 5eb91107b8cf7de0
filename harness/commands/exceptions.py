"""``harness exceptions``: Table 4 statistics (and bound checks) for meshes."""

from __future__ import annotations

import argparse

from harness.commands import nonneg_int, positive_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "exceptions",
        help="Table 4: SUPA > VPA exceptions and projected-area bound checks per model",
    )
    p.add_argument(
        "meshes", nargs="+", metavar="MESH", help="mesh file, model name or procedural:NAME"
    )
    p.add_argument(
        "--directions", type=positive_int, default=484, metavar="N", help="direction count"
    )
    p.add_argument("--method", default="stratified", help="stratified (square N) or fibonacci")
    p.add_argument(
        "--estimator", default="centroid", help="VPA estimator: centroid, stratified, exact or none"
    )
    p.add_argument(
        "--samples",
        type=positive_int,
        default=None,
        metavar="K",
        help="samples per face (default 1 for centroid, 4 for stratified)",
    )
    p.add_argument("--thresholds", default="0,0.001,0.01", metavar="T,T,...", help="Δx thresholds")
    p.add_argument("--out", default="results/exceptions", metavar="DIR", help="output folder")
    p.add_argument("--areas", metavar="FILE", help="also write every (C, D) array to FILE.npz")
    p.add_argument("--force-areas", action="store_true", help="allow --areas on large models")
    p.add_argument("--models", help="model search path")
    p.add_argument("--seed", type=nonneg_int, default=0, metavar="S", help="VPA sample seed")
    p.add_argument(
        "--threads", type=positive_int, default=2, metavar="T", help="ray-casting threads"
    )
    p.add_argument(
        "--block", type=positive_int, default=32, metavar="B", help="directions per block"
    )
    p.add_argument(
        "--clusters",
        choices=["csv", "parquet", "none"],
        default="csv",
        help="per-cluster table: clusters.csv, clusters.parquet (columnar) or none",
    )
    p.add_argument(
        "--executor",
        choices=["local", "dask"],
        default="local",
        help="dask: directions as tasks on Dask workers (identical results)",
    )
    p.add_argument("--scheduler", metavar="ADDR", help="Dask scheduler address (tcp://host:8786)")
    p.add_argument(
        "--workers",
        type=positive_int,
        default=2,
        metavar="N",
        help="LocalCluster workers (no --scheduler)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.add_argument(
        "--profile",
        metavar="FILE",
        help="write each stage's wall and CPU seconds, memory and steal share to FILE (CSV)",
    )
    p.set_defaults(func=cmd_exceptions)


def parse_thresholds(text: str) -> tuple[float, ...]:
    """``"0,0.001,0.01"`` -> ``(0.0, 0.001, 0.01)``; bad input is a one-line HarnessError."""
    import math

    from harness.errors import HarnessError

    parts = [s.strip() for s in text.split(",")]
    try:
        values = tuple(float(s) for s in parts)
    except ValueError:
        raise HarnessError(
            f"--thresholds: expected comma-separated numbers like 0,0.001,0.01, got {text!r}"
        ) from None
    if not values or not all(math.isfinite(v) and v >= 0 for v in values):
        raise HarnessError(f"--thresholds: need finite numbers >= 0, got {text!r}")
    if len(set(values)) != len(values):
        raise HarnessError(f"--thresholds: values must be distinct, got {text!r}")
    return values


def cmd_exceptions(args: argparse.Namespace) -> int:
    import pandas as pd

    from harness.config import Config, DirectionsConfig, StatsConfig, VpaConfig
    from harness.pipeline import ExceptionsParams, check_config, exceptions_experiment

    samples = (
        args.samples if args.samples is not None else (4 if args.estimator == "stratified" else 1)
    )
    config = Config(
        experiment="exceptions",
        name="exceptions",
        models=tuple(args.meshes),
        out=args.out,
        directions=DirectionsConfig(count=args.directions, method=args.method),
        vpa=VpaConfig(
            estimator=args.estimator, samples=samples, seed=args.seed, threads=args.threads
        ),
        stats=StatsConfig(thresholds=parse_thresholds(args.thresholds), block=args.block),
        params=ExceptionsParams(areas=False, force_areas=args.force_areas, clusters=args.clusters),
        source="harness exceptions",
    )
    from pathlib import Path

    from harness.io import check_output_dir, check_output_file, output_folder
    from harness.stages import Stages

    check_config(config)
    check_output_dir(args.out)  # every output path checked before computing
    for flag, path in (("--areas", args.areas), ("--profile", args.profile)):
        if path:
            check_output_file(path, flag)
    stages = Stages(progress=not args.quiet)
    out = Path(args.out)
    kwargs = dict(areas=args.areas, models=args.models, stages=stages, executor=args.executor,
                  scheduler=args.scheduler, workers=args.workers)  # fmt: skip
    if args.executor == "dask" and len(args.meshes) > 1:  # a restart-safe collection: in place
        exceptions_experiment(config, out_dir=out, **kwargs)
    else:
        with output_folder(out) as stage:  # all outputs appear together, or none
            if args.areas and Path(args.areas).resolve().is_relative_to(out.resolve()):
                # inside --out: staged too, or the swap would drop it
                kwargs["areas"] = stage / Path(args.areas).resolve().relative_to(out.resolve())
            exceptions_experiment(config, out_dir=stage, **kwargs)
    if args.profile:
        from harness.io import atomic_write_csv

        atomic_write_csv(args.profile, pd.DataFrame(stages.rows))
    table = pd.read_csv(out / "table4.csv")
    cols = [c for c in table.columns if c.startswith(("pct_gt", "avg_max", "max_ge"))]
    print(table[["model", *cols, "rays", "seconds"]].to_string(index=False))
    wrote = [out / "table4.csv"]
    if args.clusters != "none" and (out / f"clusters.{args.clusters}").is_file():
        wrote.append(out / f"clusters.{args.clusters}")
    print(f"wrote {' and '.join(str(p) for p in wrote)}")
    return 0
