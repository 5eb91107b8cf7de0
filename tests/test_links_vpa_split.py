"""Exact VPA in the split of a node's flux (``split_vpa="exact"``): only the split changes."""

from __future__ import annotations

import numpy as np
import pytest

from harness.errors import HarnessError
from harness.procedural import crinkled_sheet, grid
from harness.radiosity.pushpull import ExactSplit
from harness.radiosity.scene import SceneObject, make_scene, transform_mesh
from harness.radiosity.solver import solve
from harness.radiosity.state import SolveOptions, SolverState
from harness.radiosity.volume import build_nodes
from harness.rays import RayScene


def _obj(name, mesh, rho, emit):
    return SceneObject(name, mesh, np.array([rho, rho + 0.1, rho + 0.2]), np.full(3, emit))


def _panel(z=1.5):
    """A 1×1 panel at height z facing down (-z), centred over the unit square."""
    m = grid(2, 2, 1.0, normalise=False)
    return transform_mesh(m, 1.0, None, np.array([0.0, 0.0, z]), flip=True)


def _bumpy_scene():
    """A crinkled sheet lit from the side, ~60° off its mean normal, by a near panel and a far
    one (linked to coarse clusters, whose flux the push splits): its clusters are curved,
    hide their own faces and hold faces that face away."""
    sheet = crinkled_sheet(10, 10, amplitude=0.12, waves=1.5, normalise=False)
    rot = np.array([0.0, -60.0, 0.0])
    near = transform_mesh(_panel(0.0), 1.0, rot, np.array([-1, 0, 0.4]))
    far = transform_mesh(_panel(0.0), 2.0, rot, np.array([-8, 0, 4.0]))
    objs = [_obj("sheet", sheet, 0.5, 0.0), _obj("near", near, 0.0, 1.0)]
    return make_scene([*objs, _obj("far", far, 0.0, 4.0)])


def _state(scene, split, eps=1e-4):
    """The solver state after two refinements and a sweep, then set to split by ``split``."""
    nodes = build_nodes(scene)
    opts = SolveOptions("L1", eps, "error", 16, 0, 64, 0.1, 0)
    with RayScene(scene.mesh, threads=1) as rays:
        st = SolverState(scene, nodes, rays, opts)
        st.touched[nodes.root] = True
        st.force[nodes.root] = True
        none = np.zeros(0, np.int64)
        st.refine(none, none, np.array([nodes.root]))
        st.sweep(2)
        st.rerefine()
    if split == "exact":
        st.exact = ExactSplit(scene.scene_mesh, nodes)
    return st


def test_exact_split_changes_only_the_split_and_conserves_flux():
    scene = _bumpy_scene()
    sup, ex = _state(scene, "supa", 1e-3), _state(scene, "exact", 1e-3)
    np.testing.assert_array_equal(sup.links.Kab, ex.links.Kab)
    for st in (sup, ex):
        st.sweep(2)  # leaf rule "none": H is the flux per area, no internal form factor
    n = ex.nodes
    np.testing.assert_array_equal(sup.Pown, ex.Pown)  # the links' gather is the same
    sol = ex.solution_nodes()
    split = sol[ex.expanded[sol] & ~n.is_volume[n.parent[sol]]]
    assert len(split) >= 5
    for st in (sup, ex):
        pushed = (st.Ptot - st.Pown)[n.left[split]] + (st.Ptot - st.Pown)[n.right[split]]
        phi = st.Ptot[split]
        ok = phi > 0
        assert ok.sum() >= 3  # pushed flux: the far panel's coarse links
        np.testing.assert_allclose(pushed[ok], phi[ok], rtol=1e-10, atol=0)
    leaves = sol[~ex.expanded[sol]]
    np.testing.assert_allclose(sup.Ptot[leaves].sum(0), ex.Ptot[leaves].sum(0), rtol=1e-10)
    moved = np.abs(sup.Ptot[leaves] - ex.Ptot[leaves]).max() / sup.Ptot[leaves].max()
    assert moved > 5e-4  # the push's split did change
    Hs, He = sup.faces(2)[1], ex.faces(2)[1]
    a = scene.areas[:, None]
    np.testing.assert_allclose((He * a).sum(0), (Hs * a).sum(0), rtol=1e-10)
    assert np.abs(He - Hs).max() > 0.05 * Hs.max()  # and the faces' split much more


def test_exact_split_of_flat_clusters_is_supa():
    """Two facing squares: every face of a cluster faces the light unhidden, VPA = SUPA."""
    floor = grid(4, 4, 1.0, normalise=False)
    scene = make_scene([_obj("floor", floor, 0.5, 0.0), _obj("light", _panel(), 0.3, 1.0)])
    kw = {"epsilon": 1e-3, "final_rays": 0, "direct_samples": 0, "max_iter": 4}
    a = solve(scene, **kw)
    b = solve(scene, split_vpa="exact", **kw)
    assert a.stats["links"] == b.stats["links"]
    np.testing.assert_allclose(b.B, a.B, rtol=1e-9, atol=1e-12)


def test_split_vpa_rejects_unknown():
    with pytest.raises(HarnessError, match="split_vpa"):
        solve(_bumpy_scene(), split_vpa="nupa")
