"""Radiosity on scenes of meshes: scene files, the face cluster solver, a per-face reference.

* :mod:`harness.radiosity.scene` — scene files (TOML) into a ``Scene``.
* :mod:`harness.radiosity.solver` — the face cluster radiosity solver.
* :mod:`harness.radiosity.reference` — Monte-Carlo gathering on the input faces.
* :mod:`harness.radiosity.compare` — L1 / L2 / L∞ errors of a solution against the reference.
* :mod:`harness.radiosity.output` — per-face CSV, coloured PLYs, a PNG rendering.
"""
