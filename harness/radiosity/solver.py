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
* **Independent oracle and transfer samples.** A link is evaluated twice
  with independent sample sets (:func:`oracle_seed`, :func:`transfer_seed`):
  the first gives its bounds ``Ḡ − G̲`` and the refinement decision, the second,
  made only for kept links, its transfers. With one set, a link is kept
  exactly when its samples happen to lie far apart (small ``Ḡ``, small
  transfer) and split when they lie close: the kept links' transfers are
  biased low. In the empty 4 × 4 × 3 room of ``room_buddha.toml`` at the
  defaults this lost 11% of the power (absorbed / emitted 0.887 → 0.986), and
  on ``room_buddha`` the L1 error against the reference fell from 9.4% to 5.7%
  at ``epsilon = 1e-3`` (measured). It costs the kept links' rays once more.
* **Gather.** Per link and RGB channel, ``Φ_own[b] += B_a K_ab`` (flux) and
  ``I_own[b] += B_a T_ab`` (irradiance vector), and the same for ``a``.
* **Push** (energy-consistent). Top-down, a child's flux is its own plus its
  share of its parent's (:func:`.pushpull.flux_share`): the children's clipped vector
  fluxes ``w_c = (I_parent · S_c)⁺`` split the parent's flux ``Φ_p`` as
  ``Φ_p w_c / Σw`` when ``Φ_p ≤ Σw`` and ``w_c + (Φ_p − Σw) A_c / A_p`` beyond (the
  part the vector sum cancelled, by area), so what a node gathers is exactly
  what its leaves get. A child's irradiance vector is its own plus its
  parent's if that faces it (``w_c > 0``; §5 clipping on push). The vector
  only decides the split: with the flux pushed as ``(I · S_c)⁺`` alone, as
  before, light reaching a curved cluster from behind its mean plane, and
  light whose vectors cancel, was lost (the thesis's approximation).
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
* **Fine levels are touched only on demand.** Attributes exist for all nodes
  (cheap sums), but links, rays and push-pull only where refinement went;
  ``nodes_touched`` counts the distinct nodes that were ever a link endpoint,
  a solution node or an expanded volume node.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from harness.errors import HarnessError
from harness.radiosity import gather
from harness.radiosity.gather import final_gather, gather_passes
from harness.radiosity.links import make_links
from harness.radiosity.pushpull import face_output, gather_flux, push_pull
from harness.radiosity.scene import Scene
from harness.radiosity.volume import SceneNodes, build_nodes
from harness.rays import RayScene, step_distance

log = logging.getLogger(__name__)

NORMS = ("L1", "L2", "Linf")
SUBDIVIDE = ("error", "area")
LEAF = ("thesis", "balance", "none")
_LEAF_CODE = {"thesis": 0, "balance": 1, "none": 2}
DEFAULT_EPSILON = 1e-4
"""Default threshold: on ``room_buddha.toml`` (100,776 faces) L1 error 2.7% against a
reference with 0.15% noise, 3.8 s of iterations on 2 cores (1e-3: 5.2%, 1.0 s; 3e-4: 3.6%,
2.4 s; ``harness solve --epsilon E`` then ``harness compare``, measured)."""
DEFAULT_RAYS = 16
"""Default samples (visibility rays) per link (32 at 1e-4: 2.5%, 19 s, measured before the
visible-projected-area flux)."""
DEFAULT_MAX_SAMPLES = 256
"""Most samples of a kept link's transfer estimate (:meth:`_Solver.samples_needed`).
Measured at the default epsilon, against ``max_samples = visibility_rays`` (none added):
Cornell (absorbed + escaped) / emitted at seeds 0–5 99.2–100.5% (97.5–99.5%); room_buddha
Buddha L1 23.8% (28.1%), overall 2.84% (2.97%), 21k of 46k links re-made, 3× the CPU time
(64 samples for every link instead: 15.1%, 2.34%, 6×)."""
DEFAULT_REL_NOISE = 0.1
"""A kept link's transfer gets more samples while its predicted relative standard error
exceeds this (:meth:`_Solver.samples_needed`)."""
RESAMPLE = 4
"""Factor by which a noisy link's samples grow each time it is re-made."""
ATTRIBUTION_FLOOR = 1e-3
"""Below this fraction of Ḡ − G̲ the attributed errors are ignored (the area rule decides)."""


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
    """

    B: np.ndarray
    H: np.ndarray
    history: pd.DataFrame
    stats: dict = field(default_factory=dict)
    leaf_of_face: np.ndarray | None = None


@dataclass(frozen=True)
class SolveOptions:
    """Settings of one solve that the solver state reads (see :func:`solve`)."""

    norm: str
    epsilon: float
    subdivide: str
    visibility_rays: int
    seed: int
    max_samples: int
    rel_noise: float


@dataclass
class LinkSet:
    """The kept links (a[i], b[i]) and what the gather and re-refinement need of them.

    ``Tab, Tba`` (n, 3) irradiance vectors, ``Kab, Kba`` (n,) fluxes per unit radiosity
    (:func:`~harness.radiosity.links.make_links`), ``gdiff`` (n,) the bound width, ``side``
    (n,) int8 the end to split (:meth:`_Solver.split_side`), ``s_ab, s_ba, k_ab, k_ba``
    (n,) the oracle's ``M``-sample transfer estimates and their standard errors and ``m`` (n,) the
    samples of the kept transfer.
    """

    a: np.ndarray
    b: np.ndarray
    Tab: np.ndarray
    Tba: np.ndarray
    Kab: np.ndarray
    Kba: np.ndarray
    gdiff: np.ndarray
    side: np.ndarray
    s_ab: np.ndarray
    s_ba: np.ndarray
    k_ab: np.ndarray
    k_ba: np.ndarray
    m: np.ndarray

    @classmethod
    def empty(cls) -> LinkSet:
        i, v, f = np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0)
        return cls(i, i, v, v, f, f, f, np.zeros(0, np.int8), f, f, f, f, i)

    def __len__(self) -> int:
        return len(self.a)

    def take(self, keep: np.ndarray) -> LinkSet:
        return LinkSet(*(getattr(self, k)[keep] for k in _LINK_FIELDS))

    def extend(self, more: list[LinkSet]) -> None:
        for k in _LINK_FIELDS:
            setattr(self, k, np.concatenate([getattr(self, k), *(getattr(m_, k) for m_ in more)]))


_LINK_FIELDS = ("a", "b", "Tab", "Tba", "Kab", "Kba", "gdiff", "side", "s_ab", "s_ba", "k_ab",
                "k_ba", "m")  # fmt: skip
_T_FIELDS = ("Tab", "Tba", "Kab", "Kba", "s_ab", "s_ba")


def _ratio(s: np.ndarray, k: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(k > 0, s / k, 0.0)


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


def oracle_seed(seed: int) -> int:
    """Seed of the samples that decide whether a link is refined (its bounds)."""
    return 2 * int(seed)


def transfer_seed(seed: int) -> int:
    """Seed of the independent samples that estimate a kept link's transfer."""
    return 2 * int(seed) + 1


class _Solver:
    """State of one solve (internal; see :func:`solve`)."""

    def __init__(self, scene: Scene, nodes: SceneNodes, rays: RayScene, opts: SolveOptions) -> None:
        self.scene, self.nodes, self.rays = scene, nodes, rays
        self.M = int(opts.visibility_rays)
        self.max_samples = max(int(opts.max_samples), self.M)
        self.rel_noise = float(opts.rel_noise)
        self.seed = int(opts.seed)
        self.subdivide = opts.subdivide
        N = nodes.n_nodes
        m = scene.mesh
        self.to_unit = (m.offset, float(m.scale))
        self.step = step_distance(m)
        E_obj = np.stack([o.emission for o in scene.objects]).astype(np.float64)
        rho_obj = np.stack([o.reflectance for o in scene.objects]).astype(np.float64)
        self.E_obj, self.rho_obj = E_obj, rho_obj
        power = float((scene.areas * scene.emission.mean(axis=1)).sum())
        a_tot = float(scene.areas.sum())
        norm = opts.norm
        self.thr = (
            float(opts.epsilon) * power * {"L1": 1.0, "L2": a_tot**-0.5, "Linf": 1 / a_tot}[norm]
        )
        A = nodes.A
        safe = np.where(A > 0, A, np.inf)
        self.w = {"L1": np.ones(N), "L2": 1.0 / np.sqrt(safe), "Linf": 1.0 / safe}[norm]
        self.w[nodes.is_volume] = 0.0
        # Radiosity starts at the emission (uniform per object); volume nodes carry none.
        self.B = np.zeros((N, 3))
        cl = ~nodes.is_volume
        self.B[cl] = E_obj[nodes.obj[cl]]
        self.bm = self.B.mean(axis=1)
        self.expanded = np.zeros(N, bool)
        self.touched = np.zeros(N, bool)
        self.force = np.zeros(N, bool)
        self.Iown = np.zeros((N, 3, 3))
        self.Itot = np.zeros((N, 3, 3))
        self.Pown = np.zeros((N, 3))
        self.Ptot = np.zeros((N, 3))
        self.links = LinkSet.empty()
        self.rays_cast = 0
        self.links_made = 0

    # --- errors -------------------------------------------------------------------------
    def link_error(self, a: np.ndarray, b: np.ndarray, gdiff: np.ndarray) -> np.ndarray:
        return gdiff * np.maximum(self.bm[a] * self.w[b], self.bm[b] * self.w[a])

    def self_error(self, c: np.ndarray) -> np.ndarray:
        n = self.nodes
        return (n.fint_hi[c] - n.fint_lo[c]) * n.A[c] * self.bm[c] * self.w[c]

    def split_side(self, L: dict[str, np.ndarray]) -> np.ndarray:
        """0: split a, 1: split b, -1: neither can be split."""
        fa, fb = self.nodes.is_face[L["a"]], self.nodes.is_face[L["b"]]
        by_area = L["p_b"] > L["p_a"]
        if self.subdivide == "error":
            attributed = (L["e_a"] + L["e_b"]) > ATTRIBUTION_FLOOR * L["gdiff"]
            want_b = np.where(attributed, L["e_b"] > L["e_a"], by_area)
        else:
            want_b = by_area
        want_b = np.where(fa, True, np.where(fb, False, want_b))
        side = want_b.astype(np.int8)
        side[fa & fb] = -1
        return side

    # --- structure ----------------------------------------------------------------------
    def split(self, a: np.ndarray, b: np.ndarray, split_b: np.ndarray):
        """Children pairs of links split at one end, and the split face clusters."""
        n = self.nodes
        c = np.where(split_b, b, a)
        other = np.where(split_b, a, b)
        kids = np.concatenate([n.left[c], n.right[c]])
        oth = np.concatenate([other, other])
        need = c[~n.is_volume[c]]
        return np.minimum(kids, oth), np.maximum(kids, oth), need

    def expand(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Expand the self-interactions of X that need it; returns new pairs and self checks."""
        n = self.nodes
        X = np.unique(X)
        X = X[~self.expanded[X] & ~n.is_face[X]]
        go = self.force[X] | n.is_volume[X] | (self.self_error(X) > self.thr)
        self.force[X] = False
        E = X[go]
        if not len(E):
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
        self.expanded[E] = True
        self.touched[E] = True
        l, r = n.left[E], n.right[E]
        for kid in (l, r):
            fresh = kid[~self.touched[kid]]
            par = n.parent[fresh]
            self.B[fresh] = self.B[par]
            self.bm[fresh] = self.bm[par]
            self.touched[kid] = True
        return np.minimum(l, r), np.maximum(l, r), np.concatenate([l, r])

    def refine(self, pa: np.ndarray, pb: np.ndarray, X: np.ndarray) -> int:
        """Process pending pairs and self checks until nothing more is split; returns links made."""
        n = self.nodes
        made = 0
        kept = []
        while len(pa) or len(X):
            if len(X):
                na, nb, X = self.expand(X)
                pa, pb = np.concatenate([pa, na]), np.concatenate([pb, nb])
                continue
            vol = n.is_volume[pa] | n.is_volume[pb]
            new_a, new_b, forced = [], [], []
            if vol.any():
                va, vb = pa[vol], pb[vol]
                diag_a = np.linalg.norm(n.box_hi[va] - n.box_lo[va], axis=1)
                diag_b = np.linalg.norm(n.box_hi[vb] - n.box_lo[vb], axis=1)
                split_b = np.where(
                    n.is_volume[va] & n.is_volume[vb], diag_b > diag_a, n.is_volume[vb]
                )
                sa, sb, f = self.split(va, vb, split_b)
                new_a.append(sa)
                new_b.append(sb)
                forced.append(f)
            ea, eb = pa[~vol], pb[~vol]
            if len(ea):
                L, cast = make_links(
                    n, self.rays, self.to_unit, self.step, ea, eb, self.M, oracle_seed(self.seed)
                )
                self.rays_cast += cast
                made += len(ea)
                self.touched[ea] = True
                self.touched[eb] = True
                side = self.split_side(L)
                err = self.link_error(ea, eb, L["gdiff"])
                go = (err > self.thr) & (side >= 0)
                keep = ~go
                ka, kb = ea[keep], eb[keep]
                oracle = [L[k][keep] for k in ("s_ab", "s_ba", "Kab", "Kba")]
                m = self.samples_needed(ka, kb, *oracle, np.full(len(ka), self.M))
                T = self.transfers(ka, kb, m)
                Tk = (T["Tab"], T["Tba"], T["Kab"], T["Kba"])
                kept.append(LinkSet(ka, kb, *Tk, L["gdiff"][keep], side[keep], *oracle, m))
                if go.any():
                    sa, sb, f = self.split(ea[go], eb[go], side[go] == 1)
                    new_a.append(sa)
                    new_b.append(sb)
                    forced.append(f)
            pa = np.concatenate(new_a) if new_a else np.zeros(0, np.int64)
            pb = np.concatenate(new_b) if new_b else np.zeros(0, np.int64)
            if forced:
                f = np.concatenate(forced)
                f = f[~self.expanded[f]]
                self.force[f] = True
                X = f
        if kept:
            self.links.extend(kept)
        self.links_made += made
        return made

    def noise_error(self, a, b, s_ab, s_ba) -> np.ndarray:
        """Flux error of a link's transfer estimate from its samples' spread."""
        return np.maximum(self.bm[a] * self.w[b] * s_ab, self.bm[b] * self.w[a] * s_ba)

    def samples_needed(self, a, b, s_ab, s_ba, K_ab, K_ba, m0) -> np.ndarray:
        """Transfer samples of links whose *oracle* standard errors ``s_ab, s_ba`` (from
        ``self.M`` samples) predict a noise error above the threshold: ``m0`` times
        :data:`RESAMPLE` to the smallest power that brings it below, at most
        ``max_samples``. Deciding from the oracle's samples, not the transfer's own, keeps
        the choice independent of the estimate (choosing by the transfer's own spread
        re-made exactly the links whose samples hit the kernel's tail: on room_buddha the
        Buddha's bias went from -4.7% to -18.9%, measured)."""
        m = m0.copy()
        err = self.noise_error(a, b, s_ab, s_ba)
        rel = np.maximum(_ratio(s_ab, K_ab), _ratio(s_ba, K_ba))
        while True:
            pred = np.sqrt(self.M / m)
            noisy = (err * pred > self.thr) | (rel * pred > self.rel_noise)
            more = noisy & (m * RESAMPLE <= self.max_samples)
            if not more.any():
                return m
            m[more] *= RESAMPLE

    def transfers(self, a: np.ndarray, b: np.ndarray, m: np.ndarray) -> dict:
        """Transfer estimates of links from ``m[i]`` samples each (independent seed)."""
        T = {k: np.zeros((len(a), 3) if k in ("Tab", "Tba") else len(a)) for k in _T_FIELDS}
        for mc in np.unique(m):
            idx = np.flatnonzero(m == mc)
            R, cast = make_links(
                self.nodes, self.rays, self.to_unit, self.step, a[idx], b[idx], int(mc),
                transfer_seed(self.seed),
            )  # fmt: skip
            self.rays_cast += cast
            for k in _T_FIELDS:
                T[k][idx] = R[k]
        return T

    def resample(self) -> None:
        """Re-make the kept links whose predicted transfer noise now exceeds the threshold."""
        L = self.links
        m = self.samples_needed(L.a, L.b, L.s_ab, L.s_ba, L.k_ab, L.k_ba, L.m)
        idx = np.flatnonzero(m > L.m)
        if not len(idx):
            return
        T = self.transfers(L.a[idx], L.b[idx], m[idx])
        for k in ("Tab", "Tba", "Kab", "Kba"):
            getattr(L, k)[idx] = T[k]
        L.m[idx] = m[idx]

    def rerefine(self) -> int:
        """Re-check every link and every leaf self-interaction with the current radiosity."""
        self.resample()
        n, L = self.nodes, self.links
        err = self.link_error(L.a, L.b, L.gdiff)
        go = (err > self.thr) & (L.side >= 0)
        pa = pb = np.zeros(0, np.int64)
        X = np.zeros(0, np.int64)
        if go.any():
            sa, sb, f = self.split(L.a[go], L.b[go], L.side[go] == 1)
            self.links = L = L.take(~go)
            pa, pb = sa, sb
            f = f[~self.expanded[f]]
            self.force[f] = True
            X = f
        leaves = np.nonzero(self.touched & ~self.expanded & ~n.is_face & ~n.is_volume)[0]
        X = np.concatenate([X, leaves])
        return self.refine(pa, pb, X)

    # --- solution -----------------------------------------------------------------------
    def solution_nodes(self) -> np.ndarray:
        return np.nonzero(self.touched & ~self.nodes.is_volume)[0][::-1].copy()

    def sweep(self, mode: int) -> float:
        """Gather, push-pull; returns the largest radiosity change relative to the largest B."""
        n, L = self.nodes, self.links
        sol = self.solution_nodes()
        old = self.B[sol].copy()
        self.Iown[sol] = 0.0
        self.Pown[sol] = 0.0
        gather_flux(L.a, L.b, L.Tab, L.Tba, L.Kab, L.Kba, self.B, self.Iown, self.Pown)
        push_pull(
            sol, n.parent, n.left, n.right, self.expanded, n.is_volume, n.obj, n.S, n.A,
            n.fint_lo, self.E_obj, self.rho_obj, self.Iown, self.Itot, self.Pown, self.Ptot,
            self.B, mode,
        )  # fmt: skip
        self.bm[sol] = self.B[sol].mean(axis=1)
        new = self.B[sol]
        scale = max(float(new.max()) if len(new) else 0.0, 1e-300)
        return float(np.abs(new - old).max()) / scale if len(new) else 0.0

    def faces(self, mode: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n, F = self.nodes, self.scene.n_faces
        leaves = np.nonzero(self.touched & ~self.expanded & ~n.is_volume)[0]
        Bf = np.zeros((F, 3))
        Hf = np.zeros((F, 3))
        leaf_of = np.full(F, -1, np.int64)
        face_output(
            leaves, n.gstart, n.gend, n.gorder, n.S, n.A, n.fint_lo, n.obj, self.E_obj,
            self.rho_obj, n.area_normals, self.scene.areas, self.Itot, self.Ptot, mode, Bf, Hf,
            leaf_of,
        )  # fmt: skip
        return Bf, Hf, leaf_of


def solve(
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
    max_samples: int = DEFAULT_MAX_SAMPLES,
    rel_noise: float = DEFAULT_REL_NOISE,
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
    max_samples : int
        Most samples of a kept link's transfer: a link whose oracle samples predict a
        transfer standard error times radiosity above the threshold gets 4× the samples
        (repeatedly, re-checked every iteration), up to this (``visibility_rays``: never).

    Returns
    -------
    SolveResult
    """
    _check(norm, subdivide, leaf, epsilon, visibility_rays)
    t_start = time.perf_counter()
    if nodes is None:
        nodes = build_nodes(scene)
    t_nodes = time.perf_counter() - t_start
    mode = _LEAF_CODE[leaf]
    opts = SolveOptions(
        norm, float(epsilon), subdivide, int(visibility_rays), int(seed), int(max_samples),
        float(rel_noise),
    )  # fmt: skip
    rows = []
    with RayScene(scene.mesh, threads=threads) as rays:
        st = _Solver(scene, nodes, rays, opts)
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
                int(gather_samples), seed, gather.NEAR,
            )  # fmt: skip
            st.rays_cast += cast
            Bf, Hf, passes = gather_passes(
                pf, pg, coef, Bf, scene.emission, scene.reflectance, gather_iter, tol
            )
        t_gather = time.perf_counter() - t_gather
    if not converged:
        log.warning("solve: no convergence after %d iterations (change %.3g)", max_iter, change)
    A = scene.areas[:, None]
    emitted = (A * scene.emission).sum(axis=0)
    absorbed = (A * (1.0 - scene.reflectance) * Hf).sum(axis=0)
    stats = {
        "norm": norm,
        "epsilon": float(epsilon),
        "subdivide": subdivide,
        "leaf": leaf,
        "visibility_rays": int(visibility_rays),
        "max_samples": int(max_samples),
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
        "rays_gather": st.rays_cast - rays_solve,
        "gather_passes": passes,
        "seconds_hierarchy": nodes.seconds_hierarchy,
        "seconds_attributes": nodes.seconds_attributes,
        "seconds": time.perf_counter() - t_start,
        "emitted": emitted.tolist(),
        "absorbed": absorbed.tolist(),
    }
    return SolveResult(B=Bf, H=Hf, history=pd.DataFrame(rows), stats=stats, leaf_of_face=leaf_of)
