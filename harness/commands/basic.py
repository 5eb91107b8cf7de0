"""``harness info`` and ``harness run``."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="print mesh checks (counts, warnings) for each model")
    p.add_argument(
        "meshes", nargs="+", metavar="MESH", help="mesh file, model name or procedural:NAME"
    )
    p.add_argument("--models", help="model search path (default: $HARNESS_MODEL_PATH or ./models)")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("run", help="run an experiment config (configs/*.toml)")
    p.add_argument("configs", nargs="+", metavar="CONFIG")
    p.add_argument("--out", metavar="DIR", help="results folder (default: each config's out)")
    p.add_argument("--models", help="model search path")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_run)


def cmd_info(args: argparse.Namespace) -> int:
    import logging

    from harness.mesh import check_mesh
    from harness.models import resolve_model

    logging.getLogger("harness.models").setLevel(logging.ERROR)  # printed below instead
    meshes = [resolve_model(spec, args.models) for spec in args.meshes]
    for spec, mesh in zip(args.meshes, meshes, strict=True):
        r = check_mesh(mesh)
        print(
            f"{spec}: {r.faces} faces, {r.vertices} vertices, {r.components} component(s), "
            f"{r.boundary_edges} boundary edges, model scale {mesh.scale:.6g}"
        )
        for line in r.warnings():
            print(f"  warning: {line}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    import dataclasses
    from contextlib import nullcontext
    from pathlib import Path

    from harness.api import run
    from harness.config import load_config
    from harness.errors import HarnessError
    from harness.io import check_output_dir
    from harness.models import use_models
    from harness.stages import quiet

    configs = [load_config(path) for path in args.configs]  # validate all before running any
    if args.out:
        configs = [dataclasses.replace(cfg, out=str(args.out)) for cfg in configs]
    seen: dict[Path, str] = {}
    for cfg in configs:  # every output folder checked before anything runs
        check_output_dir(cfg.out_dir, f"{cfg.source}: out/name")
        folder = cfg.out_dir.resolve()
        if folder in seen:
            raise HarnessError(f"{cfg.source} and {seen[folder]}: both write {cfg.out_dir}")
        seen[folder] = cfg.source
    with use_models(args.models), quiet() if args.quiet else nullcontext():
        for cfg in configs:
            out = run(cfg)  # staged and swapped in whole: nothing half-written, nothing stale
            print(f"{cfg.name}: wrote {out}")
    return 0
