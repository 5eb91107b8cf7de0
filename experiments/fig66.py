"""Fig. 66: the largest SUPA/VPA exceptions drawn as two orthographic views each.

Clusters: :func:`harness.select.largest_exceptions` (top ``count`` by Δx_max
among clusters with ≥ ``min_faces`` faces) of the first model found. The
per-cluster maxima come from table4's ``clusters.csv`` when it holds the
model (no rays re-traced), else from :func:`harness.pipeline.run_exceptions`.
Views: along ω (the worst direction), and side-on to ω (towards the box up
axis, perpendicular to ω), where the layers that hide faces along ω show.
Offending faces: front-facing along ω but hidden within the cluster
(:func:`harness.select.face_visibility`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from experiments import common
from harness import plots, select
from harness.config import Config, register_experiment
from harness.pipeline import run_exceptions


@dataclass(frozen=True)
class Fig66Params:
    """``count`` exceptions with ≥ ``min_faces`` faces; ``clusters_csv`` from a table4 run."""

    count: int = 2
    min_faces: int = 16
    clusters_csv: str = "results/table4/clusters.csv"


@register_experiment("fig66", Fig66Params)
def run(config: Config) -> Path:
    p: Fig66Params = config.params
    rep = common.start(config, "Fig. 66: the largest SUPA/VPA exceptions")
    skipped: list[str] = []
    m = next(common.models(config, skipped, "fig66"), None)
    if not common.skipped_note(rep, skipped, m is not None):
        return rep.write()
    dirs = common.directions(config)
    src = Path(p.clusters_csv)
    clusters = pd.read_csv(src) if src.is_file() else pd.DataFrame()
    if not clusters.empty and "model" in clusters.columns:
        clusters = clusters[clusters["model"] == m.spec]
    if clusters.empty or len(clusters) != m.tree.n_nodes:
        _, clusters, _ = run_exceptions(m.mesh, config, tree=m.tree)
        where = "computed here (centroid VPA)"
    else:
        where = f"read from `{src}`"
    top = select.largest_exceptions(clusters, p.count, p.min_faces)
    rep.text(
        f"Model `{m.spec}`; per-cluster Δx_max over {len(dirs)} directions {where}. The "
        f"{p.count} largest with ≥ {p.min_faces} faces are drawn; red faces face ω and are "
        "counted in SUPA but are hidden by the cluster itself (centroid ray).\n\n"
        + common.tree_note([m])
    )
    rows = []
    for rank, r in enumerate(top.itertuples(index=False), 1):
        c, k = int(r.cluster), int(r.dx_argmax)
        faces = m.tree.faces_of(c)
        w = dirs[k]
        visible = select.face_visibility(m.mesh, faces, w)
        front = m.mesh.area_normals[faces] @ w > 0
        tri = m.mesh.triangles[faces].reshape(len(faces), 9)
        df = pd.DataFrame(tri, columns=[f"{a}{j}" for j in range(3) for a in "xyz"])
        df.insert(0, "face", faces)
        df["offending"] = front & ~visible
        df["model"], df["cluster"], df["dx"] = m.spec, c, float(r.dx_max)
        stem = f"fig66_{rank}"
        rep.csv(df, stem)
        views = (w, select.side_view(w, m.attrs.frame[c, 2]))
        rep.figure(
            plots.plot_exception_views(df, views),
            stem,
            f"Fig. 66 ({rank}): {m.spec} cluster {c} ({len(faces)} faces, depth "
            f"{m.tree.depth[c]}), Δx_max = {r.dx_max:.4f} at ω = ({w[0]:+.2f}, {w[1]:+.2f}, "
            f"{w[2]:+.2f}); left along ω, right side-on.",
        )
        rows.append(
            {
                "rank": rank,
                "cluster": c,
                "faces": len(faces),
                "dx_max": float(r.dx_max),
                "hidden front faces": int(df["offending"].sum()),
                "hidden front area / A": float(
                    (m.mesh.area_normals[faces] @ w).clip(0)[df["offending"]].sum() / m.attrs.A[c]
                ),
            }
        )
    if rows:
        rep.table(pd.DataFrame(rows), "Drawn exceptions", csv="exceptions")
        rep.claim(
            "“The surface spur marked on the left is obscured in the rotated view … but is "
            "still counted in the SUPA, leading to an exception.” (Fig. 66)",
            "; ".join(
                f"cluster {x['cluster']}: {x['hidden front faces']} hidden front faces"
                for x in rows
            ),
            "reproduced (each drawn exception has front faces hidden within the cluster)"
            if all(x["hidden front faces"] > 0 for x in rows)
            else "differs (an exception without hidden front faces)",
        )
    return rep.write()
