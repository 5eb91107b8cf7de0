"""The flat tree layout: contiguous ranges, depths, validation, save/load, ancestors."""

from __future__ import annotations

import numpy as np
import pytest

from harness.errors import HarnessError
from harness.tree import from_merges, load_tree


def _chain(n):
    """A maximally lopsided tree: each merge adds one face to the previous cluster."""
    left = [0] + [n + k - 1 for k in range(1, n - 1)]
    right = list(range(1, n))
    return from_merges(n, left, right)


def test_ranges_are_unions_of_children():
    t = from_merges(5, [3, 0, 5, 6], [4, 1, 2, 7])
    for c in range(5, 9):
        kids = np.concatenate([t.faces_of(t.left[c]), t.faces_of(t.right[c])])
        np.testing.assert_array_equal(np.sort(t.faces_of(c)), np.sort(kids))
        assert t.depth[t.left[c]] == t.depth[c] + 1
    np.testing.assert_array_equal(np.sort(t.order), np.arange(5))
    np.testing.assert_array_equal(t.sizes[:5], 1)
    assert t.root == 8 and t.parent[t.root] == -1 and t.sizes[t.root] == 5
    np.testing.assert_array_equal(t.order[t.position], np.arange(5))


def test_range_sums_match_direct_sums():
    t = _chain(6)
    q = np.random.default_rng(0).standard_normal((6, 3))
    sums = t.range_sums(q)
    for c in range(t.n_nodes):
        np.testing.assert_allclose(sums[c], q[t.faces_of(c)].sum(axis=0), rtol=1e-12)


@pytest.mark.parametrize(
    ("left", "right"),
    [([0, 0], [1, 2]), ([0, 1], [1, 2]), ([0, 4], [1, 2]), ([0], [1])],
)
def test_invalid_merges_are_rejected(left, right):
    with pytest.raises(ValueError):
        from_merges(3, left, right)


def test_save_load_round_trip(tmp_path):
    t = _chain(7)
    t.save(tmp_path / "t.npz")
    u = load_tree(tmp_path / "t.npz")
    for k, v in t.arrays().items():
        np.testing.assert_array_equal(getattr(u, k), v)
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(HarnessError, match="not a cluster tree"):
        load_tree(tmp_path / "bad.npz")
