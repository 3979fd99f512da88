"""The nested tree: parents realise exactly the non-anticipativity of every pair of leaves."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from contingency.multi.tree import nested_tree


def _chain_share(tree, a: int, b: int) -> int:
    """Controls two leaves share when each leaf copies its parent's first share[l] controls: the minimum
    share along the tree path between them (computed by walking to the common ancestor)."""
    def path(l):
        out = [l]
        while tree.parent[out[-1]] >= 0:
            out.append(tree.parent[out[-1]])
        return out
    pa, pb = path(a), path(b)
    common = next(x for x in pa if x in pb)
    edges = pa[:pa.index(common)] + pb[:pb.index(common)]
    return min((tree.share[l] for l in edges), default=10**9)


@pytest.mark.parametrize("shape", [(2,), (2, 2), (2, 3), (3, 2), (2, 2, 2)])
def test_parents_share_exactly_until_the_first_differing_humans_branch_step(shape):
    rng = np.random.default_rng(len(shape) * 10 + sum(shape))
    for _ in range(20):
        steps = [int(v) for v in rng.integers(1, 8, len(shape))]
        goals = [[f"g{i}{j}" for j in range(k)] for i, k in enumerate(shape)]
        tree = nested_tree(goals, steps)
        assert tree.n_leaves == int(np.prod(shape))
        assert sorted(tree.leaves) == sorted(itertools.product(*[range(k) for k in shape]))
        assert all(tree.parent[l] < l for l in range(tree.n_leaves))  # parents come first
        for a, b in itertools.combinations(range(tree.n_leaves), 2):
            assert _chain_share(tree, a, b) == tree.shared_steps(a, b), (steps, a, b)


def test_names_order_and_consistent_leaf():
    tree = nested_tree([["straight", "left"], ["straight", "left", "right"]], [5, 2])
    assert tree.order == (1, 0)  # the crossing human branches first
    assert tree.names()[0] == "straight+straight" and len(set(tree.names())) == 6
    assert tree.shape == (3, 2)
    l = tree.consistent({1: 2})
    assert tree.leaves[l][1] == 2
    with pytest.raises(ValueError, match=">= 1"):
        nested_tree([["a", "b"]], [0])
