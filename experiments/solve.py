"""``experiment = "solve"``: one face cluster radiosity solve, optionally scored vs a reference.

Writes ``faces.csv`` (per-face radiosity), ``solve.csv`` (per-iteration history),
``stats.json`` and, when ``reference`` names a reference ``faces.csv`` (or its
folder, e.g. from ``harness reference``), ``error.csv`` with the L1 / L2 / L∞
errors of :func:`harness.radiosity.compare.compare`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from harness.config import Config, register_experiment
from harness.errors import HarnessError
from harness.io import atomic_write_csv, atomic_write_json
from harness.radiosity.compare import compare
from harness.radiosity.output import read_faces_csv, write_faces_csv
from harness.radiosity.scene import load_scene
from harness.radiosity.solver import DEFAULT_EPSILON, DEFAULT_RAYS, solve
from harness.report import write_run_info


@dataclass(frozen=True)
class SolveParams:
    """Scene file, solver settings (see :func:`harness.radiosity.solver.solve`), reference."""

    scene: str = "configs/scenes/cornell.toml"
    norm: str = "L1"
    epsilon: float = DEFAULT_EPSILON
    subdivide: str = "error"
    leaf: str = "thesis"
    visibility_rays: int = DEFAULT_RAYS
    seed: int = 0
    max_iter: int = 50
    tol: float = 1e-4
    threads: int = 2
    reference: str = ""

    def __post_init__(self) -> None:
        for key, ok in (
            ("max_iter", self.max_iter >= 1),
            ("tol", np.isfinite(self.tol) and self.tol > 0),
            ("threads", self.threads >= 1),
            ("seed", self.seed >= 0),
            ("visibility_rays", self.visibility_rays >= 1),
            ("epsilon", np.isfinite(self.epsilon) and self.epsilon > 0),
        ):
            if not ok:
                raise HarnessError(f"{key} must be > 0 (>= 0 for seed), got {getattr(self, key)!r}")


@register_experiment("solve", SolveParams)
def run(config: Config) -> Path:
    p: SolveParams = config.params
    out = config.out_dir
    scene = load_scene(p.scene)
    ref = None
    if p.reference:  # checked before solving: a reference of another scene fails first
        from harness.api import check_same_faces
        from harness.radiosity.output import faces_frame

        ref = read_faces_csv(p.reference)
        mine = faces_frame(scene, np.zeros((scene.n_faces, 3)))
        check_same_faces(mine, ref, f"{config.source}: scene {p.scene}", p.reference)
    write_run_info(config, out)
    # every parameter but the files is a keyword of the solver
    r = solve(scene, **{k: v for k, v in asdict(p).items() if k not in ("scene", "reference")})
    if not np.isfinite(r.B).all():
        raise HarnessError(f"{p.scene}: key 'emission': the radiosity overflows float64")
    path = write_faces_csv(out / "faces.csv", scene, r.B)
    atomic_write_csv(out / "solve.csv", r.history)
    atomic_write_json(out / "stats.json", r.stats)
    if ref is not None:
        B_ref = ref[["B_r", "B_g", "B_b"]].to_numpy()
        noise = None
        if {"noise_r", "noise_g", "noise_b"} <= set(ref.columns):
            noise = ref[["noise_r", "noise_g", "noise_b"]].to_numpy()
        err = compare(r.B, B_ref, scene.areas, noise)
        row = {k: (float(v) if isinstance(v, float | np.floating) else v) for k, v in err.items()}
        atomic_write_csv(out / "error.csv", pd.DataFrame([row]))
    return path
