"""``harness sweep list|run|report``: parameter sweeps (see :mod:`harness.sweep`)."""

from __future__ import annotations

import argparse
import json
import logging

from harness.commands import positive_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="parameter sweeps over config values (configs/sweeps/*.toml)")
    ssub = p.add_subparsers(dest="sweep_command", required=True, metavar="ACTION")

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("config", metavar="CONFIG", help="sweep file (config with a [sweep] table)")
        q.add_argument(
            "--plugin",
            action="append",
            default=[],
            metavar="MODULE",
            help="import MODULE first, here and in every worker (registers extra experiments)",
        )

    q = ssub.add_parser("list", help="print the job ids, their state and their parameters")
    common(q)
    q.add_argument("--out", metavar="DIR", help="results folder (default: the config's out)")
    q.set_defaults(func=cmd_list)

    q = ssub.add_parser("run", help="run the jobs not finished yet (finished jobs are skipped)")
    common(q)
    q.add_argument(
        "--jobs", "-j", type=positive_int, default=1, metavar="N", help="worker processes"
    )
    q.add_argument("--executor", choices=("local", "dask"), default="local")
    q.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="running Dask scheduler (tcp://HOST:8786); default: a LocalCluster of --jobs workers",
    )
    q.add_argument("--out", metavar="DIR", help="results folder (default: the config's out)")
    q.add_argument("--models", help="model search path (passed to the workers)")
    q.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=cmd_run)

    q = ssub.add_parser("report", help="rewrite report.md and the plot from summary.csv")
    common(q)
    q.add_argument("--out", metavar="DIR", help="results folder (default: the config's out)")
    q.set_defaults(func=cmd_report)


def _load(args: argparse.Namespace):
    """The sweep, and the modules workers import (the ``--plugin`` ones)."""
    from harness.sweep import load_sweep, registering_modules

    imports = registering_modules(args.plugin)
    return load_sweep(args.config), imports


def cmd_list(args: argparse.Namespace) -> int:
    from harness.sweep import expand, read_done, sweep_root

    sweep, _ = _load(args)
    jobs = expand(sweep)
    root = sweep_root(sweep, args.out)
    print(f"{sweep.name}: {len(jobs)} jobs (experiment {sweep.experiment}) in {root}")
    for job in jobs:
        done = read_done(root / "jobs" / job.id, job.id)
        state = done["status"] if done else "todo"
        print(f"{job.id}  {state:<6}  {json.dumps(job.params, default=str)}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from harness.models import use_models
    from harness.stages import bar_disable
    from harness.sweep import expand, run_sweep

    if args.executor == "dask" and not args.verbose:
        import distributed  # noqa: F401  (sets its logger to INFO on import: every connection)

        logging.getLogger("distributed").setLevel(logging.WARNING)
    sweep, imports = _load(args)
    n = len(expand(sweep))
    bar = tqdm(total=n, desc=sweep.name, unit="job", disable=bar_disable(not args.quiet))

    def progress(done: dict) -> None:
        bar.update(1)
        if done["status"] != "ok":
            bar.write(f"job {done['job_id']} failed: {done['error']}")

    try:
        with use_models(args.models):  # jobs get it as HARNESS_MODEL_PATH
            result = run_sweep(
                sweep,
                out=args.out,
                executor=args.executor,
                workers=args.jobs,
                scheduler=args.scheduler,
                imports=imports,
                on_progress=progress,
            )
    except KeyboardInterrupt:
        bar.close()
        print(f"{sweep.name}: interrupted; finished jobs kept, summary.csv written", flush=True)
        raise
    bar.close()
    ran = result.total - result.skipped
    print(
        f"{sweep.name}: {result.total} jobs, {result.skipped} already finished, {ran} run: "
        f"{result.ok} ok, {result.failed} failed -> {result.summary}"
    )
    for jid, error in result.failures.items():
        print(f"  failed {jid}: {error} (retried on the next run)")
    if result.report is not None:
        print(f"report: {result.report}")
    return 1 if result.failed else 0


def cmd_report(args: argparse.Namespace) -> int:
    from harness.sweep import sweep_root, write_report

    sweep, _ = _load(args)
    print(f"report: {write_report(sweep, sweep_root(sweep, args.out))}")
    return 0
