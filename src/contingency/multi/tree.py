"""The nested contingency tree of several humans: leaves, parents and how long each pair shares controls.

Humans i = 0..H-1 each have goals ``K_i`` and a branch step ``k_i`` (control steps from now until the robot
may act on that human's goal: the certified TTL in steps, :func:`~contingency.planners.branching.
steps_from_branch_time`). A leaf is one joint hypothesis (a goal per human), ``prod K_i`` leaves. Two
leaves that differ in the goals of humans D must apply the same control at every step before the robot
can tell them apart, i.e. at steps ``k < min_{i in D} k_i`` (non-anticipativity).

The tree realises this with one parent per leaf: the humans are ordered by branch step (earliest first,
ties by index); leaves are listed in that order's lexicographic order of goal indices; the parent of a
leaf is the leaf with its *last* non-first goal set to the first one, and the two share the first
``k_j`` controls, j being that human. Following parents, two leaves share exactly the first
``min_{i in D} k_i`` controls (tested by brute force). So the tree is shared until the first human's
branch time t_1, then one subtree per goal of that human, each shared over the other humans' goals until
t_2, and so on.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Sequence

__all__ = ["NestedTree", "nested_tree", "tree_parents", "leaf_name"]


def leaf_name(goals: Sequence[str]) -> str:
    """A joint hypothesis' name: the goals of humans 0, 1, ... joined by ``+`` (e.g. ``straight+left``)."""
    return "+".join(goals)


@dataclass(frozen=True)
class NestedTree:
    """The leaves of the nested tree (see the module docstring).

    ``goals[i]``: human i's goal names (the kept ones); ``steps[i]``: its branch step k_i; ``order``: the
    humans, earliest branch first; ``leaves[l]``: the goal index of each human (human order, not branch
    order); ``parent[l]``: the parent leaf (-1 for leaf 0, the root); ``share[l]``: controls leaf l shares
    with its parent (its first ``share[l]`` control steps).
    """

    goals: tuple[tuple[str, ...], ...]
    steps: tuple[int, ...]
    order: tuple[int, ...]
    leaves: tuple[tuple[int, ...], ...]
    parent: tuple[int, ...]
    share: tuple[int, ...]

    @property
    def n_leaves(self) -> int:
        return len(self.leaves)

    @property
    def shape(self) -> tuple[int, ...]:
        """Goals per human in branch order: what the tree NLP's structure depends on."""
        return tuple(len(self.goals[i]) for i in self.order)

    def names(self) -> list[str]:
        """Each leaf's joint-hypothesis name (goals in human order)."""
        return [leaf_name([self.goals[i][g] for i, g in enumerate(leaf)]) for leaf in self.leaves]

    def shared_steps(self, a: int, b: int) -> int:
        """Controls leaves ``a`` and ``b`` share (``min`` of k_i over the humans whose goals differ)."""
        diff = [self.steps[i] for i in range(len(self.goals)) if self.leaves[a][i] != self.leaves[b][i]]
        return min(diff) if diff else max(self.steps, default=0)

    def consistent(self, decided: dict[int, int]) -> int:
        """The first leaf whose goals agree with ``decided`` (human -> goal index)."""
        for l, leaf in enumerate(self.leaves):
            if all(leaf[i] == g for i, g in decided.items()):
                return l
        raise ValueError(f"no leaf has the goals {decided}")


def tree_parents(shape: Sequence[int]) -> tuple[list[tuple[int, ...]], list[int]]:
    """(leaf goal combos in branch order, lexicographic; the parent leaf of each, -1 for the root) of a tree with
    ``shape`` goals per level: the parent sets a leaf's last non-first goal to the first (module docstring)."""
    combos = list(itertools.product(*[range(int(k)) for k in shape]))
    index = {c: i for i, c in enumerate(combos)}
    parents = []
    for c in combos:
        last = max((pos for pos, g in enumerate(c) if g), default=None)
        parents.append(-1 if last is None else index[c[:last] + (0,) + c[last + 1:]])
    return combos, parents


def nested_tree(goals: Sequence[Sequence[str]], steps: Sequence[int]) -> NestedTree:
    """The nested tree of humans with goal names ``goals[i]`` and branch steps ``steps[i]`` (>= 1)."""
    goals = tuple(tuple(str(g) for g in gs) for gs in goals)
    steps = tuple(int(k) for k in steps)
    if not goals or len(goals) != len(steps):
        raise ValueError(f"goals and steps must name the same humans (>= 1), got {len(goals)} and {len(steps)}")
    if any(not gs for gs in goals):
        raise ValueError("every human needs at least one goal")
    if any(k < 1 for k in steps):
        raise ValueError(f"branch steps must be >= 1 (the control applied now is always shared), got {steps}")
    order = tuple(sorted(range(len(goals)), key=lambda i: (steps[i], i)))
    combos, parent = tree_parents([len(goals[i]) for i in order])
    leaves, share = [], []
    for combo in combos:
        leaf = [0] * len(goals)
        for pos, i in enumerate(order):
            leaf[i] = combo[pos]
        leaves.append(tuple(leaf))
        last = max((pos for pos, g in enumerate(combo) if g), default=None)
        share.append(max(steps) if last is None else steps[order[last]])
    return NestedTree(goals, steps, order, tuple(leaves), tuple(parent), tuple(share))
