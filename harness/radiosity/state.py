"""State of one face cluster radiosity solve: links, refinement, resampling, sweeps.

The algorithm and its choices are described in :mod:`harness.radiosity.solver`, which
drives this state; :mod:`harness.radiosity.links` evaluates links and
:mod:`harness.radiosity.pushpull` holds the compiled sweep kernels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.radiosity.direct import face_direct, node_flux
from harness.radiosity.links import make_links
from harness.radiosity.patches import Patches, make_patches
from harness.radiosity.pushpull import NO_WEIGHTS, ExactSplit, face_output, gather_flux, push_pull
from harness.radiosity.reference_rays import Coincident
from harness.radiosity.scene import Scene
from harness.radiosity.volume import SceneNodes
from harness.rays import RayScene, step_distance

RESAMPLE = 4
"""Factor by which a noisy link's samples grow each time it is re-made."""
ENERGY_GUARD = 3e-3
"""With the L2 and L∞ norms, whatever epsilon, an interaction whose flux error bound exceeds this
fraction of the emitted power is refined (:mod:`.solver`, Energy guard)."""
ATTRIBUTION_FLOOR = 1e-3
"""Below this fraction of Ḡ − G̲ the attributed errors are ignored (the area rule decides)."""


@dataclass(frozen=True)
class SolveOptions:
    """Settings of one solve that the solver state reads (see :func:`.solver.solve`)."""

    norm: str
    epsilon: float
    subdivide: str
    visibility_rays: int
    seed: int
    max_samples: int
    rel_noise: float
    direct_samples: int = 0
    split_vpa: str = "supa"
    link_epsilon: float | None = None
    """Threshold of the links' refinement (None: ``epsilon``, which also sets the direct
    light's resampling)."""


@dataclass
class LinkSet:
    """The kept links (a[i], b[i]) and what the gather and re-refinement need of them.

    ``Tab, Tba`` (n, 3) irradiance vectors, ``Kab, Kba`` (n,) fluxes per unit radiosity
    (:func:`~harness.radiosity.links.make_links`), ``gdiff`` (n,) the bound width, ``side``
    (n,) int8 the end to split (:meth:`SolverState.split_side`), ``s_ab, s_ba, k_ab, k_ba``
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


def oracle_seed(seed: int) -> int:
    """Seed of the samples that decide whether a link is refined (its bounds)."""
    return 2 * int(seed)


def transfer_seed(seed: int) -> int:
    """Seed of the independent samples that estimate a kept link's transfer."""
    return 2 * int(seed) + 1


class SolverState:
    """State of one solve (internal; see :func:`solve`)."""

    def __init__(
        self,
        scene: Scene,
        nodes: SceneNodes,
        rays: RayScene,
        opts: SolveOptions,
        patches: Patches | None = None,
        coincident: Coincident | None = None,
    ) -> None:
        self.scene, self.nodes, self.rays = scene, nodes, rays
        # gather patches of the direct light (default: every face its own)
        self.patches = patches if patches is not None else make_patches(nodes, 0.0, 0.0)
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
        link_eps = opts.epsilon if opts.link_epsilon is None else opts.link_epsilon
        self.thr = float(link_eps) * power * {"L1": 1.0, "L2": a_tot**-0.5, "Linf": 1 / a_tot}[norm]
        self.guard = ENERGY_GUARD * power if opts.norm != "L1" else np.inf
        A = nodes.A
        safe = np.where(A > 0, A, np.inf)
        self.w = {"L1": np.ones(N), "L2": 1.0 / np.sqrt(safe), "Linf": 1.0 / safe}[norm]
        self.w[nodes.is_volume] = 0.0
        # Radiosity starts at the emission (uniform per object); volume nodes carry none.
        self.B = np.zeros((N, 3))
        cl = ~nodes.is_volume
        self.B[cl] = E_obj[nodes.obj[cl]]
        # With the direct light at the faces (module docstring) links send B - E only.
        self.Dface = np.zeros((scene.n_faces, 3))
        self.Pd = np.zeros((N, 3))
        self.send_off = np.zeros((N, 3))
        self.direct = opts.direct_samples > 0
        self.inv_A = 1.0 / safe
        if self.direct:
            tol = min(float(opts.epsilon), ENERGY_GUARD) * power
            self.Dface, cast = face_direct(
                rays, scene, self.patches, opts.direct_samples, opts.seed, tol,
                coincident=coincident,
            )  # fmt: skip
            self.rays_cast_direct = cast
            self.Pd = node_flux(nodes, scene.areas, self.Dface)
            self.send_off[cl] = E_obj[nodes.obj[cl]]
            ok = cl & (A > 0)
            self.B[ok] += rho_obj[nodes.obj[ok]] * self.Pd[ok] / A[ok, None]
        self.bm = (self.B - self.send_off).mean(axis=1)
        self.expanded = np.zeros(N, bool)
        self.touched = np.zeros(N, bool)
        self.force = np.zeros(N, bool)
        self.Iown = np.zeros((N, 3, 3))
        self.Itot = np.zeros((N, 3, 3))
        self.Pown = np.zeros((N, 3))
        self.Ptot = np.zeros((N, 3))
        self.links = LinkSet.empty()
        self.rays_cast = getattr(self, "rays_cast_direct", 0)
        self.links_made = 0
        self.exact = ExactSplit(scene.scene_mesh, nodes) if opts.split_vpa == "exact" else None

    # --- errors -------------------------------------------------------------------------
    def link_error(self, a: np.ndarray, b: np.ndarray, gdiff: np.ndarray) -> np.ndarray:
        return gdiff * np.maximum(self.bm[a] * self.w[b], self.bm[b] * self.w[a])

    def self_error(self, c: np.ndarray) -> np.ndarray:
        n = self.nodes
        return (n.fint_hi[c] - n.fint_lo[c]) * n.A[c] * self.bm[c] * self.w[c]

    def link_refine(self, a: np.ndarray, b: np.ndarray, gdiff: np.ndarray) -> np.ndarray:
        """Links to refine: error above the threshold, or flux error above the guard."""
        flux_err = gdiff * np.maximum(self.bm[a], self.bm[b])
        return (self.link_error(a, b, gdiff) > self.thr) | (flux_err > self.guard)

    def self_refine(self, c: np.ndarray) -> np.ndarray:
        """Self-interactions to expand: error above the threshold or flux error above the guard."""
        n = self.nodes
        flux_err = (n.fint_hi[c] - n.fint_lo[c]) * n.A[c] * self.bm[c]
        return (self.self_error(c) > self.thr) | (flux_err > self.guard)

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
        go = self.force[X] | n.is_volume[X] | self.self_refine(X)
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
            if self.direct:  # the parent's reflected light and the child's own direct light
                cp = ~n.is_volume[par]
                f, p = fresh[cp], par[cp]
                dB = self.Pd[f] * self.inv_A[f, None] - self.Pd[p] * self.inv_A[p, None]
                self.B[f] = np.maximum(self.B[p] + self.rho_obj[n.obj[f]] * dB, self.send_off[f])
            else:
                self.B[fresh] = self.B[par]
            self.bm[fresh] = (self.B[fresh] - self.send_off[fresh]).mean(axis=1)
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
                go = self.link_refine(ea, eb, L["gdiff"]) & (side >= 0)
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
        re-made exactly the links whose samples hit the kernel's tail, and biased them)."""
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
        go = self.link_refine(L.a, L.b, L.gdiff) & (L.side >= 0)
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
        send = self.B - self.send_off
        gather_flux(L.a, L.b, L.Tab, L.Tba, L.Kab, L.Kba, send, self.Iown, self.Pown)
        args = (
            sol, (n.parent, n.left, n.right, self.expanded, n.is_volume, n.obj),
            (n.S, n.A, n.fint_lo), (self.E_obj, self.rho_obj),
            (self.Iown, self.Itot, self.Pown, self.Ptot, self.Pd), self.B, mode,
        )  # fmt: skip
        if self.exact is None:
            push_pull(*args, NO_WEIGHTS)
        else:
            self.exact.push_pull(*args)
        self.bm[sol] = (self.B[sol] - self.send_off[sol]).mean(axis=1)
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
            leaves, (n.gstart, n.gend, n.gorder, n.A, n.fint_lo, n.obj),
            (n.area_normals, self.scene.areas, self.Dface), (self.E_obj, self.rho_obj),
            (self.Itot, self.Ptot), mode, (Bf, Hf, leaf_of),
            NO_WEIGHTS if self.exact is None else self.exact.face_weights(leaves, self.Itot),
        )  # fmt: skip
        return Bf, Hf, leaf_of
