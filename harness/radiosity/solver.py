"""Face cluster radiosity (docs/math.md §12): links, refinement, gather, push-pull.

The algorithm, and the choices it makes (see also :mod:`harness.radiosity.links`
for how a link is evaluated and :mod:`harness.radiosity.volume` for the node space):

* **Start.** The only initial interaction is the top node's self-interaction.
  A volume node's self-interaction is always expanded into its children's
  self-interactions plus a link between the two children, and a link touching
  a volume node is always split on that side (both volume: the larger box
  diagonal), so volume nodes are never link endpoints. What reaches the face
  clusters are object-root pairs and object-root self-interactions.
* **Self-interaction of a face cluster** ``c`` is *unexpanded* while ``c`` is a
  leaf of the solution: its interreflection is the internal form factor of
  the leaf rule below, with error ``(F̄_int − F̲_int) B̃_c`` (irradiance;
  Eqs. 69, 72). Expanding it makes ``self(left)``, ``self(right)`` and the
  link ``(left, right)``. It is expanded when that error exceeds the
  threshold, and always before a link is split at ``c`` (so an unexpanded
  node never has links below it, and the unexpanded nodes reached from the
  object roots are exactly the leaves of the solution). A single face has no
  self-interaction.
* **Refinement.** A link's error is ``(Ḡ − G̲) · max(B̃_a w_b, B̃_b w_a)`` with
  ``B̃`` the channel mean of the current radiosity and the receiver weight
  ``w`` of the norm (Table 3, on irradiance): L1 ``w = 1`` (flux, the BFA
  metric), L2 ``w = 1/√A_r``, L∞ ``w = 1/A_r``. A self-interaction's error is
  the same with ``Ḡ − G̲ = A_c (F̄_int − F̲_int)``. The threshold is
  ``epsilon · P_E · n`` with ``P_E = Σ_f A_f Ē_f`` the scene's emitted power and
  ``n = 1, 1/√A_tot, 1/A_tot`` for L1, L2, L∞ (``A_tot`` the scene's area): the
  three norms agree on a receiver the size of the whole scene, so one epsilon
  means a similar accuracy. A refined link is split at the end chosen by
  ``subdivide``: ``"error"`` — the end with the larger attributed error
  (Eqs. 64–65; when both attributed errors are below 1e-3 of ``Ḡ − G̲``,
  i.e. both ends are flat and the error is the kernel's variation, the
  larger mean upper projected area); ``"area"`` — the larger mean upper
  projected area. A single face is never split (the other end is, if it can
  be). Every iteration re-checks every link and every leaf's
  self-interaction with the new radiosities.
* **Energy guard.** With the L2 and L∞ norms, whatever epsilon, an interaction whose
  *flux* error (the L1 error above) exceeds :data:`~harness.radiosity.state.ENERGY_GUARD`
  of the emitted power is refined too. Their thresholds allow a receiver of area ``A_r``
  a flux error of ``epsilon P_E (A_r / A_tot)`` (L∞) or ``epsilon P_E √(A_r / A_tot)``
  (L2): at a loose epsilon (≥ 1) that is more than the whole interreflection of a room,
  and the room's unexpanded self-interaction, whose ``F̲_int`` is 0, kept none of it.
  With L1 the threshold is a flux error already, chosen by epsilon.
* **Direct light at the faces** (``direct_samples > 0``, the default; :mod:`.direct`).
  Each face's direct irradiance ``D_f`` from the emitters is estimated once at the face
  (exact unoccluded point-to-triangle form factors minus a shadow-ray control variate),
  and links carry only the reflected radiosity ``B − E``; a leaf's flux is its links'
  plus ``Σ_f A_f D_f``, and each face adds its own ``D_f`` to its share of the links'
  flux. The refinement oracle weighs links by the mean of ``B − E``, so links from an
  emitter that reflects nothing are never refined. A node made fresh by refinement
  starts from its parent's reflected radiosity plus its own direct light.
* **Independent oracle and transfer samples.** A link is evaluated twice
  with independent sample sets (:func:`oracle_seed`, :func:`transfer_seed`):
  the first gives its bounds ``Ḡ − G̲`` and the refinement decision, the second,
  made only for kept links, its transfers. With one set, a link is kept
  exactly when its samples happen to lie far apart (small ``Ḡ``, small
  transfer) and split when they lie close: the kept links' transfers are
  biased low, and the scene loses power. It costs the kept links' rays once more.
* **Gather.** Per link and RGB channel, ``Φ_own[b] += B_a K_ab`` (flux) and
  ``I_own[b] += B_a T_ab`` (irradiance vector), and the same for ``a``.
* **Push** (energy-consistent). Top-down, a child's flux is its own plus its
  share of its parent's (:func:`.pushpull.flux_share`): the children's clipped vector
  fluxes ``w_c = (I_parent · S_c)⁺`` split the parent's flux ``Φ_p`` as
  ``Φ_p w_c / Σw`` when ``Φ_p ≤ Σw`` and ``w_c + (Φ_p − Σw) A_c / A_p`` beyond (the
  part the vector sum cancelled, by area), so what a node gathers is exactly
  what its leaves get. A child's irradiance vector is its own plus its
  parent's if that faces it (``w_c > 0``; §5 clipping on push). The vector
  only decides the split: with the flux pushed as ``(I · S_c)⁺`` alone (the
  thesis's approximation), light reaching a curved cluster from behind its mean
  plane, and light whose vectors cancel, would be lost.
* **Leaf radiosity** (§11), with the leaf's flux ``Φ`` and the internal form
  factor ``F_int = F̲_int = max(0, 1 − Σ P_k / A)`` (Eq. 72, the six-sample
  bound), zero for flat and convex leaves as the thesis's checks of Eq. 68
  require (a flat cluster and a sphere both have ``F_int = 0``); the SUPA bound
  ``1 − |S|/A`` (Eq. 69) gives a sphere ``F_int = 1``, and with transfers that
  let out a face's whole power it made energy. ``leaf="thesis"``
  ``B = E + ρ Φ / A_ext`` with ``A_ext = A (1 − F_int)``; ``"balance"``
  ``B = (E + ρ Φ / A) / (1 − ρ F_int)`` (power balance); ``"none"``
  ``B = E + ρ Φ / A``.
* **Pull.** ``B_parent = Σ B_c A_c / A_parent``. Iterate (Jacobi) until the
  largest change of a node's radiosity is below ``tol`` times the largest
  radiosity and no link or self-interaction was refined in the iteration.
* **Per-face output.** The faces of a solution leaf ``c`` share its flux ``Φ``
  by :func:`.pushpull.flux_share` with ``w_f = (I_c · a_f)⁺`` (the leaf's irradiance vector
  clipped by each face's own normal) and the face areas, so that the faces
  receive exactly ``Φ``, giving an external irradiance ``h_f``; then ``thesis``:
  ``H_f = h_f A/A_ext``, ``balance``: ``B_f = (E + ρ h_f)/(1 − ρ F_int)``,
  ``H_f = h_f + F_int B_f``, ``none``: ``H_f = h_f``; ``B_f = E + ρ H_f``. ``H`` is
  the total irradiance (internal interreflection included), so the absorbed
  power is ``Σ_f (1 − ρ_f) H_f A_f``. Area-averaging ``B_f`` over the leaf
  gives the leaf's ``B``.
* **Final ray gather** (``final_rays > 0``, the default; :mod:`.ray_gather`). The faces'
  shares of a leaf's flux ignore what the leaf's own faces hide from each other (a
  statue's crevices), so each face finally gathers ``B − E`` (``B`` without the direct
  light at the faces) from stratified cosine rays, starting from the converged
  hierarchical solution and iterated on the fixed rays until converged: the hierarchy
  gives it its start (fewer passes), not its limit.
* **Gather patches** (:mod:`.patches`). The final gather's rays and the direct light's
  samples are cast per patch (the highest face clusters of diagonal at most
  ``patch_size`` of the scene's and normals within ``patch_cone`` degrees; single faces
  elsewhere) and reweighted to each face's normal, so their cost follows the patches
  rather than the faces; a patch in penumbra takes its direct light face by face.
* **Epsilon is the accuracy knob.** Without explicit ``final_rays`` /
  ``direct_samples``, both scale as ``ε^(-1/2)`` from 16 / 16 at the default
  (:func:`samples_for`), so the gather's noise falls with epsilon as the links' error does;
  below the default the patches' size and cone shrink as ``ε^(1/2)``, to one face per patch
  at :data:`PATCH_EPSILON_END` (:func:`patches_for`).
  Under the converged final ray gather the links stop refining at
  :data:`LINK_EPSILON_FLOOR`: the gather's answer does not depend on them.
* **Direct light only from small emitters.** Where more than
  :data:`~harness.radiosity.direct.MAX_EMITTER_SHARE` of the scene's area emits (a
  furnace), light sampling is off (:func:`~harness.radiosity.direct.light_sampled`): the
  links and the gather rays carry the emitted light.
* **Fine levels are touched only on demand.** Attributes exist for all nodes
  (cheap sums), but links, rays and push-pull only where refinement went;
  ``nodes_touched`` counts the distinct nodes that were ever a link endpoint,
  a solution node or an expanded volume node.
"""

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from harness.errors import HarnessError
from harness.radiosity.direct import light_sampled
from harness.radiosity.gather import final_gather, gather_passes
from harness.radiosity.patches import make_patches
from harness.radiosity.ray_gather import ray_gather
from harness.radiosity.reference_rays import coincident_of
from harness.radiosity.scene import Scene
from harness.radiosity.state import SolveOptions, SolverState
from harness.radiosity.volume import SceneNodes, build_nodes
from harness.rays import RayScene

log = logging.getLogger(__name__)

NORMS = ("L1", "L2", "Linf")
SUBDIVIDE = ("error", "area")
LEAF = ("thesis", "balance", "none")
_LEAF_CODE = {"thesis": 0, "balance": 1, "none": 2}
DEFAULT_EPSILON = 1e-4
"""Default threshold: a trade-off of the error against the reference and the iterations'
time on ``room_buddha.toml`` (``harness solve --epsilon E`` then ``harness compare``; the
measurements are in CHANGELOG.md)."""
DEFAULT_RAYS = 16
"""Default samples (visibility rays) per link: twice as many gained little accuracy for
their cost (CHANGELOG.md)."""
DEFAULT_MAX_SAMPLES = 256
"""Most samples of a kept link's transfer estimate
(:meth:`~harness.radiosity.state.SolverState.samples_needed`) when the links' solution is the
answer (no final ray gather, or a fixed number of its passes): only the noisy links get
more samples, which costs less than raising the samples of every link for the same energy
balance and error (the measurements are in CHANGELOG.md). Under the converged final ray
gather the links only start it, and no link is resampled (``solve(max_samples=None)``)."""
DEFAULT_REL_NOISE = 0.1
"""A kept link's transfer gets more samples while its predicted relative standard error
exceeds this (:meth:`~harness.radiosity.state.SolverState.samples_needed`)."""
DEFAULT_DIRECT_SAMPLES = 16
"""Light samples per gather patch of the direct light evaluated at the faces (:mod:`.direct`;
0: the links carry the emitters' light too, as in the thesis), at the default epsilon
(:func:`samples_for` scales it with epsilon; a patch in partial shadow takes them per face)."""

DEFAULT_FINAL_RAYS = 16
"""Pilot cosine rays per gather patch of the final ray gather (:mod:`.ray_gather`, three
times as many again by area × deviation), iterated to convergence, at the default epsilon
(:func:`samples_for` scales it with epsilon)."""
SAMPLE_LIMITS = ((4, 512), (4, 512))
"""Least and most final-gather rays and light samples that :func:`samples_for` gives (the
most are reached at ε 1e-7; the gather keeps 28 bytes per ray, so the rays per patch times
the patches bound its memory)."""
LINK_EPSILON_FLOOR = 1e-2
"""Under the converged final ray gather the links are refined at ``max(ε, this)``: the
gather's fixed point does not depend on them (they only start it, a pass or two more from a
coarser start), so finer links would cost time for nothing (measurements: CHANGELOG.md); the
rays and light samples still follow ``ε`` (:func:`samples_for`), and so does the direct
light's resampling."""


def samples_for(epsilon: float) -> tuple[int, int]:
    """Final-gather rays and light samples per patch that go with ``epsilon``.

    ``DEFAULT_FINAL_RAYS`` and ``DEFAULT_DIRECT_SAMPLES`` at the default epsilon, scaled by
    ``(DEFAULT_EPSILON / epsilon)^(1/2)`` and clamped to :data:`SAMPLE_LIMITS`: their noise
    ``∝ 1/√N`` then falls with epsilon as the links' error does, so epsilon is the one
    accuracy knob (explicit ``final_rays`` / ``direct_samples`` override it).
    """
    scale = np.sqrt(DEFAULT_EPSILON / float(epsilon))
    (r_lo, r_hi), (d_lo, d_hi) = SAMPLE_LIMITS
    rays = int(np.clip(round(DEFAULT_FINAL_RAYS * scale), r_lo, r_hi))
    return rays, int(np.clip(round(DEFAULT_DIRECT_SAMPLES * scale), d_lo, d_hi))


DEFAULT_PATCH_SIZE = 0.02
"""Largest diagonal of a gather patch as a fraction of the scene's (:mod:`.patches`), at the
default epsilon and looser (:func:`patches_for` shrinks it with epsilon)."""
DEFAULT_PATCH_CONE = 15.0
"""Largest angle (degrees) of a gather patch's face normals to its mean normal, at the
default epsilon and looser (:func:`patches_for` shrinks it with epsilon)."""
PATCH_EPSILON_END = 1e-7
"""At this epsilon and below every face is its own gather patch (:func:`patches_for`): the
per-face gather, with the samples per face near the reference's most (:data:`SAMPLE_LIMITS`)."""


def patches_for(epsilon: float) -> tuple[float, float]:
    """Gather patch size (fraction of the scene's diagonal) and cone (degrees) for ``epsilon``.

    :data:`DEFAULT_PATCH_SIZE` and :data:`DEFAULT_PATCH_CONE` at the default epsilon and
    looser; tighter, both scaled by ``(epsilon / DEFAULT_EPSILON)^(1/2)``, the inverse of the
    samples' growth (:func:`samples_for`), so that the error the faces of a patch share (its
    rays' shadowing, which does not fall with the samples) shrinks as the samples' noise
    does; size 0 (one face per patch) at :data:`PATCH_EPSILON_END` and below. Explicit
    ``patch_size`` / ``patch_cone`` override it.
    """
    if float(epsilon) <= PATCH_EPSILON_END:
        return 0.0, 0.0
    scale = min(1.0, np.sqrt(float(epsilon) / DEFAULT_EPSILON))
    return DEFAULT_PATCH_SIZE * scale, DEFAULT_PATCH_CONE * scale


DEFAULT_FINAL_PASSES = 0
"""Passes of the final ray gather: 0, until converged (a fixed count leaves the hierarchy's
errors at the hit faces times ``ρ^p``: Buddha bias −3.3% after one pass, −1.7% after two)."""


@dataclass(frozen=True, eq=False)
class SolveResult:
    """A converged face cluster radiosity solution.

    Attributes
    ----------
    B : (F, 3) float64
        Radiosity per combined face, RGB.
    H : (F, 3) float64
        Total irradiance per face (``B = E + ρ H``).
    history : pandas.DataFrame
        One row per iteration: iteration, links, links_made, nodes_touched, rays, seconds, change.
    stats : dict
        Totals and settings (links, nodes, rays, seconds, energy terms, ...).
    leaf_of_face : (F,) int64
        Global node id of the solution leaf containing each face.
    B_links, H_links : (F, 3) float64 or None
        The hierarchical solution at the faces before the final ray gather (None without
        it): what the links alone give.
    """

    B: np.ndarray
    H: np.ndarray
    history: pd.DataFrame
    stats: dict = field(default_factory=dict)
    leaf_of_face: np.ndarray | None = None
    B_links: np.ndarray | None = None
    H_links: np.ndarray | None = None


def _check(norm: str, subdivide: str, leaf: str, epsilon: float, rays: int) -> None:
    for name, value, valid in (
        ("norm", norm, NORMS),
        ("subdivide", subdivide, SUBDIVIDE),
        ("leaf", leaf, LEAF),
    ):
        if value not in valid:
            raise HarnessError(f"solve: {name} must be one of {', '.join(valid)}, got {value!r}")
    if not (epsilon > 0 and np.isfinite(epsilon)):
        raise HarnessError(f"solve: epsilon must be a positive number, got {epsilon!r}")
    if int(rays) < 1:
        raise HarnessError(f"solve: visibility_rays must be >= 1, got {rays!r}")


def solve(  # noqa: PLR0913 (the public keyword API, one option per CLI flag)
    scene: Scene,
    norm: str = "L1",
    epsilon: float = DEFAULT_EPSILON,
    subdivide: str = "error",
    leaf: str = "thesis",
    visibility_rays: int = DEFAULT_RAYS,
    seed: int = 0,
    max_iter: int = 50,
    tol: float = 1e-4,
    threads: int = 2,
    nodes: SceneNodes | None = None,
    gather_samples: int = 0,
    gather_iter: int = 50,
    max_samples: int | None = None,
    rel_noise: float = DEFAULT_REL_NOISE,
    direct_samples: int | None = None,
    final_rays: int | None = None,
    final_passes: int = DEFAULT_FINAL_PASSES,
    patch_size: float | None = None,
    patch_cone: float | None = None,
    split_vpa: str = "supa",
    link_epsilon: float | None = None,
) -> SolveResult:
    """Solve radiosity on a scene with face cluster hierarchical radiosity (module docstring).

    Parameters
    ----------
    scene : Scene
    norm : {"L1", "L2", "Linf"}
        Error norm that drives refinement (Table 3).
    epsilon : float
        Refinement threshold relative to the scene's emitted power (see module docstring).
    subdivide : {"error", "area"}
        Which end of a link to split (§9).
    leaf : {"thesis", "balance", "none"}
        Leaf cluster radiosity rule (§11).
    visibility_rays : int
        Samples (and visibility rays) per link, ``M``.
    seed : int
        Seeds every link's samples (results do not depend on ``threads``).
    max_iter : int
        Most gather / push-pull / re-refine iterations.
    tol : float
        Convergence: largest radiosity change relative to the largest radiosity.
    threads : int
        Ray-tracing threads.
    nodes : SceneNodes, optional
        Prebuilt :func:`~harness.radiosity.volume.build_nodes` of ``scene`` (reuse across solves).
    gather_samples : int
        Sample pairs per (face, link) of the final gather (:mod:`harness.radiosity.gather`);
        0 (default): none, the faces share their leaf's flux. Its cost grows with the links
        near each face: fine for the furnaces of tests/test_solver.py (4: ~0.7M pairs for 768
        faces), ~2,000 pairs per face (211M) at 1 on room_buddha, so off by default.
    gather_iter : int
        Most Jacobi passes of the gather on its fixed pairs.
    max_samples : int, optional
        Most samples of a kept link's transfer: a link whose oracle samples predict a
        transfer standard error times radiosity above the threshold gets 4× the samples
        (repeatedly, re-checked every iteration), up to this (``visibility_rays``: never).
        None: ``visibility_rays`` (no resampling) under the converged final ray gather
        (``final_rays > 0``, ``final_passes=0``), whose fixed point does not depend on the
        links, else :data:`DEFAULT_MAX_SAMPLES`.
    rel_noise : float
        A kept link also gets more samples while its predicted relative standard error
        exceeds this.
    direct_samples : int, optional
        Light samples per patch (area-boosted) of the direct light taken at the faces
        (:mod:`harness.radiosity.direct`); 0: the links carry the emitters' light as well;
        None: :func:`samples_for` ``epsilon``.
    final_rays : int, optional
        Pilot cosine rays per patch (three times as many again by area × deviation,
        :data:`~harness.radiosity.ray_gather.GATHER_EXTRA`) of the gather from the
        converged solution (:mod:`harness.radiosity.ray_gather`, after the pair gather if
        both are on); 0: none, the faces keep their share of the hierarchy's flux; None:
        :func:`samples_for` ``epsilon``.
    final_passes : int
        Jacobi passes of that gather on its fixed rays (each a bounce more from the rays,
        one less from the hierarchy); 0 (default): until the largest change is below
        ``tol``, as the reference iterates.
    patch_size : float, optional
        Largest bounding-box diagonal of a gather patch, as a fraction of the scene's
        (:mod:`harness.radiosity.patches`); 0: every face its own patch; None:
        :func:`patches_for` ``epsilon``.
    patch_cone : float, optional
        Largest angle in degrees between a patch face's normal and the patch's mean normal;
        None: :func:`patches_for` ``epsilon``.
    split_vpa : {"supa", "exact"}
        Projected areas that split a node's flux among its children and a leaf's among its
        faces along the irradiance vector: SUPA, or the exact VPA within the node
        (:class:`~harness.radiosity.pushpull.ExactSplit`, slow: small scenes, the ablation).
    link_epsilon : float, optional
        Threshold the links refine at; None: ``max(epsilon,`` :data:`LINK_EPSILON_FLOOR`
        ``)`` under the converged final ray gather, ``epsilon`` otherwise.

    Returns
    -------
    SolveResult
    """
    _check(norm, subdivide, leaf, epsilon, visibility_rays)
    if split_vpa not in ("supa", "exact"):
        raise HarnessError(f"solve: split_vpa must be 'supa' or 'exact', got {split_vpa!r}")
    t_start = time.perf_counter()
    if nodes is None:
        nodes = build_nodes(scene)
    t_nodes = time.perf_counter() - t_start
    mode = _LEAF_CODE[leaf]
    auto_rays, auto_direct = samples_for(float(epsilon))
    final_rays = auto_rays if final_rays is None else int(final_rays)
    direct_samples = auto_direct if direct_samples is None else int(direct_samples)
    auto_size, auto_cone = patches_for(float(epsilon))
    patch_size = auto_size if patch_size is None else float(patch_size)
    patch_cone = auto_cone if patch_cone is None else float(patch_cone)
    direct_samples = direct_samples if light_sampled(scene) else 0
    converged_gather = final_rays > 0 and int(final_passes) <= 0
    if max_samples is None:  # the converged gather's fixed point does not depend on the links
        max_samples = int(visibility_rays) if converged_gather else DEFAULT_MAX_SAMPLES
    if link_epsilon is None:
        link_epsilon = max(float(epsilon), LINK_EPSILON_FLOOR) if converged_gather else epsilon
    link_epsilon = float(link_epsilon)
    if not (link_epsilon > 0 and np.isfinite(link_epsilon)):
        raise HarnessError(f"solve: link_epsilon must be a positive number, got {link_epsilon!r}")
    opts = SolveOptions(
        norm, float(epsilon), subdivide, int(visibility_rays), int(seed), int(max_samples),
        float(rel_noise), direct_samples, split_vpa, link_epsilon,
    )  # fmt: skip
    rows = []
    diag = float(np.linalg.norm(nodes.box_hi[nodes.root] - nodes.box_lo[nodes.root]))
    patches = make_patches(nodes, float(patch_size) * diag, float(patch_cone))
    coincident = coincident_of(scene) if direct_samples > 0 or final_rays > 0 else None
    with RayScene(scene.mesh, threads=threads) as rays:
        st = SolverState(scene, nodes, rays, opts, patches, coincident)
        st.touched[nodes.root] = True
        converged = False
        change = np.inf
        for it in range(int(max_iter)):
            t0 = time.perf_counter()
            rays_before = st.rays_cast
            if it == 0:
                st.force[nodes.root] = True
                made = st.refine(
                    np.zeros(0, np.int64), np.zeros(0, np.int64), np.array([nodes.root])
                )
            else:
                made = st.rerefine()
            change = st.sweep(mode)
            rows.append(
                {
                    "iteration": it,
                    "links": len(st.links),
                    "links_made": made,
                    "nodes_touched": int(st.touched.sum()),
                    "rays": st.rays_cast - rays_before,
                    "seconds": time.perf_counter() - t0,
                    "change": change,
                }
            )
            log.info("iteration %d: %s", it, rows[-1])
            if it > 0 and made == 0 and change < tol:
                converged = True
                break
        Bf, Hf, leaf_of = st.faces(mode)
        rays_solve = st.rays_cast
        t_gather = time.perf_counter()
        passes = 0
        if gather_samples > 0:
            L = st.links
            lv = np.unique(leaf_of[leaf_of >= 0])
            lv = lv[~nodes.is_face[lv]]
            src = np.concatenate([L.a, L.b, lv])
            rcv = np.concatenate([L.b, L.a, lv])
            pf, pg, coef, cast = final_gather(
                nodes, rays, st.to_unit, st.step, src, rcv, scene.areas,
                int(gather_samples), seed,
            )  # fmt: skip
            st.rays_cast += cast
            Bf, Hf, passes = gather_passes(
                pf, pg, coef, Bf, scene.emission, scene.reflectance, gather_iter, tol
            )
        t_gather = time.perf_counter() - t_gather
        t_final = time.perf_counter()
        rays_final = final_made = 0
        B_links = H_links = None
        if final_rays > 0:
            B_links, H_links = Bf, Hf
            D = st.Dface if st.direct else None
            Bf, Hf, rays_final, final_made = ray_gather(
                rays, scene, patches, Bf, Hf, D, int(final_rays), seed,
                int(final_passes), tol, coincident,
            )  # fmt: skip
            st.rays_cast += rays_final
        t_final = time.perf_counter() - t_final
    if not converged:
        log.warning("solve: no convergence after %d iterations (change %.3g)", max_iter, change)
    A = scene.areas[:, None]
    emitted = (A * scene.emission).sum(axis=0)
    absorbed = (A * (1.0 - scene.reflectance) * Hf).sum(axis=0)
    stats = {
        "norm": norm,
        "epsilon": float(epsilon),
        "link_epsilon": link_epsilon,
        "subdivide": subdivide,
        "leaf": leaf,
        "split_vpa": split_vpa,
        "visibility_rays": int(visibility_rays),
        "max_samples": int(max_samples),
        "direct_samples": int(direct_samples),
        "resampled_links": int((st.links.m > st.M).sum()),
        "seed": int(seed),
        "faces": scene.n_faces,
        "nodes": nodes.n_nodes,
        "nodes_touched": int(st.touched.sum()),
        "links": len(st.links),
        "links_made": st.links_made,
        "solution_leaves": len(np.unique(leaf_of)),
        "rays": st.rays_cast,
        "iterations": len(rows),
        "converged": converged,
        "change": float(change),
        "threshold": st.thr,
        "seconds_nodes": t_nodes,
        "seconds_gather": t_gather,
        "rays_gather": st.rays_cast - rays_solve - rays_final,
        "final_rays": int(final_rays),
        "final_passes": int(final_passes),
        "final_passes_made": final_made,
        "patch_size": float(patch_size),
        "patch_cone": float(patch_cone),
        "patches": len(patches.node),
        "seconds_final_rays": t_final,
        "rays_final": rays_final,
        "gather_passes": passes,
        "seconds_hierarchy": nodes.seconds_hierarchy,
        "seconds_attributes": nodes.seconds_attributes,
        "seconds": time.perf_counter() - t_start,
        "emitted": emitted.tolist(),
        "absorbed": absorbed.tolist(),
    }
    return SolveResult(
        B=Bf, H=Hf, history=pd.DataFrame(rows), stats=stats, leaf_of_face=leaf_of,
        B_links=B_links, H_links=H_links,
    )  # fmt: skip
