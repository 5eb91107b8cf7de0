"""Fig. 66, exact: where the thesis's one-ray VPA estimate and the exact VPA disagree most.

Clusters: :func:`harness.select.largest_disagreements` (top ``count`` by
|VPA_centroid − VPA_exact| / A among clusters with ≥ ``min_faces`` faces, each at
its worst direction) of the first model found, over every ``every``-th direction
of the config's set. Both VPAs come from the same hierarchy: centroid rays
(:func:`harness.vpa.vpa`) and the exact engine (:func:`harness.exact.exact_vpa`).
Views: along ω and side-on to it, as in Fig. 66. Marked faces: the face's
centroid ray and its exact visible fraction within the cluster
(:func:`harness.exact_layers.face_visible_fraction`) differ by at least one half
(the ray counts the face wholly visible or wholly hidden).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from experiments import common
from harness import plots, select
from harness.config import Config, register_experiment
from harness.exact import exact_vpa
from harness.exact_layers import face_visible_fraction
from harness.vpa import vpa


@dataclass(frozen=True)
class Fig66ExactParams:
    """``count`` clusters with ≥ ``min_faces`` faces, over every ``every``-th direction."""

    count: int = 3
    min_faces: int = 16
    every: int = 8


@register_experiment("fig66_exact", Fig66ExactParams)
def run(config: Config) -> Path:
    p: Fig66ExactParams = config.params
    rep = common.start(config, "Fig. 66, exact: where centroid and exact VPA disagree most")
    skipped: list[str] = []
    m = next(common.models(config, skipped, "fig66_exact"), None)
    if not common.skipped_note(rep, skipped, m is not None):
        return rep.write()
    dirs = common.directions(config)[:: max(1, p.every)]
    ex = exact_vpa(m.mesh, m.tree, dirs, threads=config.vpa.threads)
    cen = vpa(m.mesh, m.tree, dirs, estimator="centroid", threads=config.vpa.threads)
    top = select.largest_disagreements(ex, cen, m.attrs.A, m.tree.sizes, p.count, p.min_faces)
    err = np.abs(cen - ex) / np.maximum(m.attrs.A, 1e-300)[:, None]
    rep.text(
        f"Model `{m.spec}`; {len(dirs)} directions (every {p.every}th of "
        f"{config.directions.count}); mean |centroid − exact| / A over all "
        f"{err.size} (cluster, direction) pairs {err.mean():.2e}, maximum {err.max():.3f}. The "
        f"{p.count} clusters with ≥ {p.min_faces} faces where they differ most are drawn at "
        "their worst direction.\n\n" + common.tree_note([m])
    )
    rows = []
    for rank, r in enumerate(top.itertuples(index=False), 1):
        c, k = int(r.cluster), int(r.direction)
        faces = m.tree.faces_of(c)
        w = dirs[k]
        ray = select.face_visibility(m.mesh, faces, w)
        frac = face_visible_fraction(m.mesh, faces, w)
        front = m.mesh.area_normals[faces] @ w > 0
        tri = m.mesh.triangles[faces].reshape(len(faces), 9)
        df = pd.DataFrame(tri, columns=[f"{a}{j}" for j in range(3) for a in "xyz"])
        df.insert(0, "face", faces)
        df["exact_fraction"] = frac
        df["centroid_visible"] = ray
        df["offending"] = front & (np.abs(ray - frac) >= 0.5)
        df["model"], df["cluster"], df["dx"] = m.spec, c, float(r.error)
        stem = f"fig66_exact_{rank}"
        rep.csv(df, stem)
        views = (w, select.side_view(w, m.attrs.frame[c, 2]))
        rep.figure(
            plots.plot_exception_views(
                df, views,
                title=f"{m.spec}, cluster {c}: centroid − exact = {r.error:+.4f} A",
                marked="face ω and their centroid ray is off their exact visible fraction "
                "by ≥ 1/2",
            ),
            stem,
            f"Fig. 66, exact ({rank}): {m.spec} cluster {c} ({len(faces)} faces, depth "
            f"{m.tree.depth[c]}), VPA/A centroid {r.other / m.attrs.A[c]:.4f}, exact "
            f"{r.exact / m.attrs.A[c]:.4f} at ω = ({w[0]:+.2f}, {w[1]:+.2f}, {w[2]:+.2f}); "
            "left along ω, right side-on.",
        )  # fmt: skip
        area_w = (m.mesh.area_normals[faces] @ w).clip(0)
        rows.append({
            "rank": rank, "cluster": c, "faces": len(faces), "direction": k,
            "exact / A": r.exact / m.attrs.A[c], "centroid / A": r.other / m.attrs.A[c],
            "(centroid − exact) / A": float(r.error),
            "Σ a·ω (ray − fraction) / A": float((area_w * (ray - frac)).sum() / m.attrs.A[c]),
            "marked faces": int(df["offending"].sum()),
        })  # fmt: skip
    if rows:
        rep.table(pd.DataFrame(rows), "Largest disagreements", csv="disagreements")
    return rep.write()
