"""Ties on symmetric meshes: the tree must not depend on rounding at the model's scale.

The procedural teacup is a surface of revolution, so many merge costs are equal in
exact arithmetic. A one-ulp nudge, a translation by 1e6 or a scale by 1e±6 only
changes their rounding, so the hierarchy (as face sets) and the Table 4 row must stay.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_hierarchy import canonical

from harness import procedural
from harness.config import Config, DirectionsConfig, VpaConfig
from harness.hierarchy import build_hierarchy
from harness.mesh import from_arrays
from harness.pipeline import run_exceptions


def _nudged(v: np.ndarray) -> np.ndarray:
    out = v.copy()
    out[0, 0] = np.nextafter(out[0, 0], np.inf)
    return out


MOVES = {
    "ulp": _nudged,
    "every_ulp": lambda v: np.nextafter(v, np.inf),
    "translate_1e6": lambda v: v + 1e6,
    "translate_-3e6": lambda v: v - 3e6,
    "scale_1e6": lambda v: v * 1e6,
    "scale_1e-6": lambda v: v * 1e-6,
}


@pytest.fixture(scope="module")
def teacup():
    raw = procedural.teacup(normalise=False)
    tree = build_hierarchy(from_arrays(raw.vertices, raw.faces))
    return raw, canonical(tree)


@pytest.mark.parametrize("move", list(MOVES))
def test_symmetric_teacup_tree_is_invariant(teacup, move):
    raw, ref = teacup
    moved = from_arrays(MOVES[move](raw.vertices), raw.faces)
    assert canonical(build_hierarchy(moved)) == ref


def test_symmetric_teacup_table4_is_invariant():
    raw = procedural.teacup(normalise=False)
    cfg = Config(
        experiment="exceptions",
        name="ties",
        directions=DirectionsConfig(count=100),
        vpa=VpaConfig(threads=1),
    )
    rows = []
    for move in ("ulp", "translate_1e6", "scale_1e-6"):
        mesh = from_arrays(MOVES[move](raw.vertices), raw.faces, name="teacup")
        s, _, _ = run_exceptions(mesh, cfg, progress=False)
        rows.append([s["pct_gt_0"], s["pct_gt_0.001"], s["pct_gt_0.01"], s["max_ge16"]])
    rows = np.array(rows)
    assert rows[0, 0] > 0
    np.testing.assert_allclose(rows, rows[[0, 0, 0]], rtol=0, atol=1e-9)


def test_rotated_flat_grid_gives_one_tree():
    """An exactly flat regular grid ties everywhere; rotations only change rounding."""
    from test_hierarchy import rotation

    g = procedural.grid(16, 16)
    ref = canonical(build_hierarchy(from_arrays(g.vertices, g.faces)))
    for seed in (0, 1):
        t = build_hierarchy(from_arrays(g.vertices @ rotation(seed).T, g.faces))
        assert canonical(t) == ref
