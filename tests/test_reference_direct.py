"""The reference's direct term per point (harness.radiosity.reference_direct.point_direct):
its compiled pairing and shadow segments equal their numpy composition bit for bit."""

from __future__ import annotations

import numpy as np
from test_solver_direct import shadow_scene

from harness.radiosity.emitters import emitters_of, unoccluded_light
from harness.radiosity.reference_direct import COS_EPSILON, SHADOW_EPSILON, point_direct
from harness.radiosity.reference_rays import coincident_of
from harness.radiosity.walk import segment_hits
from harness.rays import RayScene, normal_offset, offset_origins
from harness.sampling import paired_strata, triangle_points


def numpy_direct(rays, scene, L, xp, own, st):
    """Test oracle: the control-variate estimate composed of numpy steps (the emitter by
    ``searchsorted`` on the area CDF, its point, the kernel, ``offset_origins``)."""
    m = scene.mesh
    em, a = L.faces, m.areas[L.faces]
    a_tot = float(L.cdf[-1])
    t = st[:, 0] * a_tot
    j = np.minimum(np.searchsorted(L.cdf, t, side="right"), len(em) - 1)
    u = np.clip((t - (L.cdf[j] - a[j])) / a[j], 0.0, np.nextafter(1.0, 0.0))
    yp = triangle_points(L.tri[j], np.stack([u, st[:, 1]], -1)[:, None])[:, 0]
    xn = m.normals[own]
    d = yp - xp
    r = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
    cx = (xn[:, 0] * d[:, 0] + xn[:, 1] * d[:, 1] + xn[:, 2] * d[:, 2]) / r
    yn = L.normals[j]
    cy = -(yn[:, 0] * d[:, 0] + yn[:, 1] * d[:, 1] + yn[:, 2] * d[:, 2]) / r
    ok = (em[j] != own) & (cx > COS_EPSILON) & (cy > COS_EPSILON)
    k = np.where(ok, cx * cy / (np.pi * r * r) * a_tot, 0.0)
    ke = k[:, None] * L.emission[j]
    test = np.flatnonzero(ke.max(axis=1) > 0)
    eps = normal_offset(m)
    origins = offset_origins(xp[test], xn[test], d[test], eps)
    dirs = offset_origins(yp[test], yn[test], -d[test], eps) - origins
    hit = segment_hits(rays, origins, dirs, 1.0 - SHADOW_EPSILON)
    blocked = (hit >= 0) & (hit != own[test]) & (hit != em[j[test]])
    out = np.empty((len(xp), 3))
    unoccluded_light(L, xp, xn, own, out)
    out[test[blocked]] -= ke[test[blocked]]
    return out, len(test)


def test_point_direct_equals_its_numpy_composition():
    """Points on every face of the shadow scene (light, blocker and floor, some in its
    penumbra): the same estimates and shadow-ray count, bit for bit."""
    scene = shadow_scene()
    L = emitters_of(scene)
    m = scene.mesh
    rng = np.random.default_rng(5)
    faces = np.arange(m.n_faces)
    xp = triangle_points(m.triangles[faces], paired_strata(rng, len(faces), 16)).reshape(-1, 3)
    own = np.repeat(faces, 16)
    st = paired_strata(rng, len(faces), 16).reshape(-1, 2)
    with RayScene(m, threads=2) as rays:
        got, cast = point_direct(rays, scene, L, xp, own, st, coincident_of(scene))
        want, cast_want = numpy_direct(rays, scene, L, xp, own, st)
    np.testing.assert_array_equal(got, want)
    assert cast == cast_want > 0
    U = np.empty_like(want)
    unoccluded_light(L, xp, m.normals[own], own, U)
    assert ((got < U).any(axis=1) & (U.max(axis=1) > 0)).sum() > 100  # shadowed samples
