"""``harness cluster``: build (or load from the cache) a mesh's face cluster hierarchy."""

from __future__ import annotations

import argparse

from harness.commands import nonneg_float


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("cluster", help="build or load the face cluster hierarchy of a mesh")
    p.add_argument("mesh", metavar="MESH", help="mesh file, model name or procedural:NAME")
    p.add_argument(
        "--out",
        metavar="FILE",
        help="write the tree, S, A and the cluster boxes (frame, center, half_extents) as .npz",
    )
    p.add_argument("--models", help="model search path (default: $HARNESS_MODEL_PATH or ./models)")
    p.add_argument(
        "--fit", type=nonneg_float, default=1.0, metavar="W", help="fit weight (default 1)"
    )
    p.add_argument(
        "--orientation",
        type=nonneg_float,
        default=1.0,
        metavar="W",
        help="orientation weight (default 1)",
    )
    p.add_argument(
        "--shape", type=nonneg_float, default=1.0, metavar="W", help="shape weight (default 1)"
    )
    p.add_argument("--no-cache", action="store_true", help="rebuild and do not touch the cache")
    p.set_defaults(func=cmd_cluster)


def cmd_cluster(args: argparse.Namespace) -> int:
    import time

    from harness.api import save_hierarchy
    from harness.attributes import compute_attributes
    from harness.config import HierarchyConfig
    from harness.errors import HarnessError
    from harness.hierarchy import build_hierarchy, cached_hierarchy, tree_summary
    from harness.models import resolve_model

    if args.out and not args.out.endswith(".npz"):
        raise HarnessError(f"--out {args.out}: must be a .npz file")
    if args.out:
        from harness.io import check_output_file

        check_output_file(args.out, "--out")  # before the (long) clustering
    mesh = resolve_model(args.mesh, args.models)
    weights = HierarchyConfig(fit=args.fit, orientation=args.orientation, shape=args.shape)
    t0 = time.perf_counter()
    if args.no_cache:
        tree, cached = build_hierarchy(mesh, weights), False
    else:
        tree, cached = cached_hierarchy(mesh, weights)
    seconds = time.perf_counter() - t0
    s = tree_summary(tree)
    print(
        f"{args.mesh}: {mesh.n_faces} faces, {s['nodes']} nodes, max depth {s['max_depth']}, "
        f"mean leaf depth {s['mean_leaf_depth']:.1f}, {s['joins']} component joins; "
        f"{'loaded' if cached else 'built'} in {seconds:.2f} s "
        f"(cached: {'yes' if cached else 'no'})"
    )
    if args.out:
        save_hierarchy(args.out, tree, compute_attributes(mesh, tree))
        print(f"wrote {args.out}")
    return 0
