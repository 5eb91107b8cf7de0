"""The Python front door: a measured mesh, the radiosity solvers, experiment configs.

>>> import harness
>>> m = harness.load("procedural:teacup")        # path, model name or procedural:NAME
>>> m.tree.n_nodes, m.attributes.A.shape         # computed on first use, then cached
(2023, (2023,))
>>> ex = m.exceptions(directions=100)            # Table 4 row and per-cluster frame
>>> ex.table[["model", "pct_gt_0"]].shape, len(ex.clusters) == m.tree.n_nodes
((1, 2), True)

A :class:`MeasuredMesh` holds the mesh and, computed lazily and cached like
``trimesh.Trimesh``'s properties, its face cluster hierarchy (``tree``, from
the content-hash cache unless ``cache=False``) and cluster ``attributes``. Its
methods wrap :func:`harness.pipeline.run_exceptions` (the streamed Table 4
statistics), the estimators of :mod:`harness.estimators` and the VPA engine of
:mod:`harness.vpa`. :func:`solve`, :func:`reference` and :func:`compare` run
the radiosity side on a scene file or :class:`~harness.radiosity.scene.Scene`;
:func:`run` runs an experiment config as ``harness run`` does.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from harness.config import (
    Config,
    DirectionsConfig,
    HierarchyConfig,
    StatsConfig,
    VpaConfig,
)
from harness.errors import HarnessError

if TYPE_CHECKING:
    from harness.attributes import ClusterAttrs
    from harness.mesh import Mesh
    from harness.radiosity.reference import ReferenceResult
    from harness.radiosity.scene import Scene
    from harness.radiosity.solver import SolveResult
    from harness.tree import ClusterTree

#: Radiosity per face, RGB: the columns ``compare`` reads from ``faces.csv``.
RADIOSITY_COLUMNS = ("B_r", "B_g", "B_b")
#: Relative tolerance on face areas when checking two ``faces.csv`` describe one scene.
AREA_RTOL = 1e-6


@dataclass(frozen=True)
class Exceptions:
    """Table 4 of one mesh: ``table`` (one row, :func:`harness.pipeline.table4_frame`
    columns) and ``clusters`` (one row per cluster: counts, Δx max and its direction,
    bound checks, the VPA and SUPA sums over the directions)."""

    table: pd.DataFrame
    clusters: pd.DataFrame


class MeasuredMesh:
    """A mesh with its face cluster hierarchy and cluster attributes, computed once.

    Parameters
    ----------
    mesh : Mesh
    name : str, optional
        How results name the model (default ``mesh.name``).
    weights : HierarchyConfig, optional
        Clustering cost weights (default: all 1).
    cache : bool
        Load / store the hierarchy in the content-hash cache (``$HARNESS_CACHE_DIR``).
    """

    def __init__(
        self,
        mesh: Mesh,
        name: str | None = None,
        weights: HierarchyConfig | None = None,
        cache: bool = True,
    ) -> None:
        self.mesh = mesh
        self.name = name or mesh.name
        self.weights = weights or HierarchyConfig()
        self.cache = cache
        #: Whether :attr:`tree` came from the cache (None until it is computed).
        self.tree_from_cache: bool | None = None

    def __repr__(self) -> str:
        return f"MeasuredMesh({self.name!r}, {self.mesh.n_faces} faces)"

    @cached_property
    def tree(self) -> ClusterTree:
        """The face cluster hierarchy (:func:`harness.hierarchy.build_hierarchy`);
        :attr:`tree_from_cache` says whether the cache had it."""
        from harness.hierarchy import build_hierarchy, cached_hierarchy

        if not self.cache:
            self.tree_from_cache = False
            return build_hierarchy(self.mesh, self.weights)
        tree, self.tree_from_cache = cached_hierarchy(self.mesh, self.weights)
        return tree

    @cached_property
    def attributes(self) -> ClusterAttrs:
        """S, A, boxes and NUPA samples of every cluster (:mod:`harness.attributes`)."""
        from harness.attributes import compute_attributes

        return compute_attributes(self.mesh, self.tree)

    def config(
        self,
        directions: int = DirectionsConfig.count,
        estimator: str = VpaConfig.estimator,
        **settings: Any,
    ) -> Config:
        """The validated experiment config :meth:`exceptions` runs with.

        ``settings`` are fields of ``[directions]`` (``method``), ``[vpa]``
        (``samples``, ``seed``, ``threads``) and ``[stats]`` (``thresholds``, ``eps``,
        ``min_faces``, ``block``); ``samples`` defaults to 1 for ``centroid`` and
        :data:`STRATIFIED_SAMPLES` for ``stratified``.
        """
        from harness.pipeline import check_config

        settings.setdefault("samples", STRATIFIED_SAMPLES if estimator == "stratified" else 1)
        sections = {"directions": DirectionsConfig, "vpa": VpaConfig, "stats": StatsConfig}
        fields = {name: {f.name for f in dataclasses.fields(cls)} for name, cls in sections.items()}
        unknown = sorted(set(settings) - set().union(*fields.values()))
        if unknown:
            valid = ", ".join(sorted(set().union(*fields.values())))
            raise HarnessError(f"{self.name}: unknown setting {unknown[0]!r} (valid: {valid})")
        values = {"directions": {"count": directions}, "vpa": {"estimator": estimator}}
        for key, value in settings.items():
            section = next(name for name, names in fields.items() if key in names)
            values.setdefault(section, {})[key] = tuple(value) if key == "thresholds" else value
        config = Config(
            experiment="exceptions",
            name=self.name,
            models=(self.name,),
            hierarchy=self.weights,
            **{name: sections[name](**v) for name, v in values.items()},
            source=self.name,
        )
        check_config(config)
        return config

    def exceptions(
        self,
        directions: int = DirectionsConfig.count,
        estimator: str = VpaConfig.estimator,
        progress: bool = False,
        **settings: Any,
    ) -> Exceptions:
        """Table 4 statistics of this mesh (:func:`harness.pipeline.run_exceptions`).

        Parameters
        ----------
        directions : int
            Direction count (484 = the thesis's; ``method`` stratified needs a square).
        estimator : {"centroid", "stratified", "none"}
            VPA estimator (``none`` traces no rays: only the unoccluded bounds).
        progress : bool
            Show a progress bar over directions.
        **settings
            See :meth:`config`.
        """
        from harness.pipeline import run_exceptions, table4_frame

        config = self.config(directions, estimator, **settings)
        summary, clusters, _ = run_exceptions(self.mesh, config, progress, tree=self.tree)
        summary["model"] = self.name
        clusters["model"] = self.name
        return Exceptions(table4_frame([summary], config.stats.thresholds), clusters)

    def areas(
        self,
        directions: int | np.ndarray = DirectionsConfig.count,
        estimators: Sequence[str] = ("supa", "nupa", "upper_obb"),
        tidy: bool = False,
        method: str = DirectionsConfig.method,
        **vpa: Any,
    ) -> dict[str, np.ndarray] | pd.DataFrame:
        """Projected areas of every cluster along every direction.

        Parameters
        ----------
        directions : int or (D, 3) float
            A direction count (``method`` set, :func:`harness.directions.sphere_directions`)
            or unit directions.
        estimators : names of :data:`harness.estimators.ESTIMATORS`, or ``centroid`` /
            ``stratified`` for the VPA (:func:`harness.vpa.vpa`, with ``vpa`` keywords
            ``samples``, ``seed``, ``threads``).
        tidy : bool
            Return a long frame (cluster, direction, estimator, area) instead.

        Returns
        -------
        dict of (C, D) float64 by estimator name, or a DataFrame of C·D·E rows.
        """
        from harness.directions import sphere_directions
        from harness.estimators import ESTIMATORS
        from harness.vpa import VPA_ESTIMATORS
        from harness.vpa import vpa as vpa_areas

        dirs = (
            sphere_directions(int(directions), method)
            if np.ndim(directions) == 0
            else np.asarray(directions, dtype=np.float64)
        )
        known = (*ESTIMATORS, *VPA_ESTIMATORS)
        for name in estimators:
            if name not in known:
                raise HarnessError(f"estimator {name!r}: unknown (one of {', '.join(known)})")
        out = {
            name: ESTIMATORS[name](self.attributes, dirs)
            if name in ESTIMATORS
            else vpa_areas(self.mesh, self.tree, dirs, name, **vpa)
            for name in estimators
        }
        if not tidy:
            return out
        C, D = self.tree.n_nodes, len(dirs)
        return pd.DataFrame(
            {
                "cluster": np.tile(np.repeat(np.arange(C), D), len(out)),
                "direction": np.tile(np.arange(D), C * len(out)),
                "estimator": np.repeat(list(out), C * D),
                "area": np.concatenate([a.ravel() for a in out.values()]),
            }
        )

    def save(self, path: str | Path) -> Path:
        """Write the hierarchy file: the tree's arrays, ``S``, ``A`` and the cluster boxes
        (``frame``, ``center``, ``half_extents``) as ``.npz`` (:func:`save_hierarchy`)."""
        return save_hierarchy(path, self.tree, self.attributes)


#: Samples per face of the stratified VPA estimator when none are given.
STRATIFIED_SAMPLES = 4


def save_hierarchy(path: str | Path, tree: ClusterTree, attrs: ClusterAttrs) -> Path:
    """The ``.npz`` hierarchy format: :meth:`ClusterTree.save` fields plus ``S`` (C, 3),
    ``A`` (C,), ``frame`` (C, 3, 3), ``center`` (C, 3), ``half_extents`` (C, 3); atomic."""
    path = Path(path)
    if path.suffix != ".npz":
        raise HarnessError(f"{path}: must be a .npz file")
    tree.save(
        path,
        S=attrs.S,
        A=attrs.A,
        frame=attrs.frame,
        center=attrs.center,
        half_extents=attrs.half_extents,
    )
    return path


def load(
    spec: str,
    models: str | None = None,
    weights: HierarchyConfig | None = None,
    cache: bool = True,
) -> MeasuredMesh:
    """A :class:`MeasuredMesh` of a model spec.

    Parameters
    ----------
    spec : str
        A mesh file, a model name on the search path (``models``, else
        ``$HARNESS_MODEL_PATH``, else ``./models``) or ``procedural:NAME``.

    Raises
    ------
    ModelNotFound
        The spec names no file and no model on the search path.
    """
    from harness.models import resolve_model

    return MeasuredMesh(resolve_model(spec, models), spec, weights, cache)


def _scene(scene: Scene | str | Path) -> Scene:
    from harness.radiosity.scene import load_scene

    return load_scene(scene) if isinstance(scene, str | Path) else scene


def solve(scene: Scene | str | Path, **options: Any) -> SolveResult:
    """Face cluster radiosity of a scene (file or Scene); ``options`` as
    :func:`harness.radiosity.solver.solve` (norm, epsilon, threads, …)."""
    from harness.radiosity.solver import solve as solve_scene

    return solve_scene(_scene(scene), **options)


def reference(scene: Scene | str | Path, **options: Any) -> ReferenceResult:
    """Monte-Carlo reference radiosity of a scene's input faces; ``options`` as
    :func:`harness.radiosity.reference.reference_solve` (rays_per_face, seed, …)."""
    from harness.radiosity.reference import reference_solve

    return reference_solve(_scene(scene), **options)


@dataclass(frozen=True)
class Comparison:
    """A solution against a reference.

    ``result``: the norms by name (:func:`harness.radiosity.compare.compare`);
    ``table``: the same as rows; ``groups``: per object and brightness quintile
    (:func:`harness.radiosity.compare.breakdown`).
    """

    result: dict[str, float]
    table: pd.DataFrame
    groups: pd.DataFrame


def compare(
    solution: str | Path | pd.DataFrame, reference: str | Path | pd.DataFrame
) -> Comparison:
    """Errors of a solution against a reference, each a run folder (its ``faces.csv``) or
    that frame; the two must list the same faces in the same order with the same areas.

    Raises
    ------
    HarnessError
        The face lists differ (the message names the first differing row).
    """
    from harness.radiosity.compare import as_table, breakdown
    from harness.radiosity.compare import compare as norms
    from harness.radiosity.output import NOISE_COLUMNS, read_faces_csv

    names = (str(solution), str(reference))
    sol, ref = (
        x if isinstance(x, pd.DataFrame) else read_faces_csv(x) for x in (solution, reference)
    )
    check_same_faces(sol, ref, *names)
    cols = list(RADIOSITY_COLUMNS)
    noise = ref[list(NOISE_COLUMNS)].to_numpy() if set(NOISE_COLUMNS) <= set(ref.columns) else None
    B, B_ref, area = sol[cols].to_numpy(), ref[cols].to_numpy(), ref["area"].to_numpy()
    result = norms(B, B_ref, area, noise)
    groups = breakdown(B, B_ref, area, ref["object"].astype(str).to_numpy(), noise)
    return Comparison(result, as_table(result), groups)


def check_same_faces(sol: pd.DataFrame, ref: pd.DataFrame, sol_name: str, ref_name: str) -> None:
    """Raise unless two ``faces.csv`` frames have the same (object, face) rows and areas."""
    where = f"{sol_name} vs {ref_name}"
    if len(sol) != len(ref):
        raise HarnessError(f"{where}: faces.csv have {len(sol)} and {len(ref)} rows")
    same = (sol["object"].astype(str).to_numpy() == ref["object"].astype(str).to_numpy()) & (
        sol["face"].to_numpy() == ref["face"].to_numpy()
    )
    if not same.all():
        k = int(np.flatnonzero(~same)[0])
        raise HarnessError(
            f"{where}: faces.csv differ at row {k} "
            f"({sol['object'][k]} face {sol['face'][k]} vs "
            f"{ref['object'][k]} face {ref['face'][k]})"
        )
    if not np.allclose(sol["area"], ref["area"], rtol=AREA_RTOL, atol=0):
        raise HarnessError(f"{where}: face areas differ (other scene?)")


def run(config: str | Path | Config, out: str | Path | None = None) -> Path:
    """Run an experiment config (file or :class:`Config`) as ``harness run`` does.

    ``out`` replaces the config's ``out`` folder; results go to ``out/<name>``,
    staged in a temporary folder and swapped in whole when the run succeeds
    (:func:`harness.io.output_folder`), unless ``config.staging`` already names
    the folder to write. Returns the path the experiment reports (its folder or
    ``report.md``), at its final place.
    """
    from harness.config import EXPERIMENTS, load_config
    from harness.io import output_folder

    cfg = load_config(config) if isinstance(config, str | Path) else config
    if out is not None:
        cfg = dataclasses.replace(cfg, out=str(out))
    _, runner = EXPERIMENTS[cfg.experiment]
    if cfg.staging:
        return Path(runner(cfg))
    final = cfg.out_dir
    with output_folder(final, f"{cfg.source or cfg.name}: out/name") as stage:
        result = Path(runner(dataclasses.replace(cfg, staging=str(stage))))
    return final / result.relative_to(stage) if result.is_relative_to(stage) else result
