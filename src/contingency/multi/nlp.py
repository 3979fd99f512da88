"""The nested contingency tree of several humans as one CasADi NLP (:class:`NestedTreeNLP`).

The single-human tree NLP (:class:`~contingency.planners.contingency.nlp._TreeNLP`, its "compact" form)
generalised: one state block and one control block per leaf (a joint hypothesis), each leaf's controls
``U_l = m_l U_parent(l) + (1 - m_l) V_l`` (exactly its parent's where the mask ``m_l`` = 1, its own where 0),
the masks parameters (the branch steps change every plan, the structure does not), and every leaf kept clear
of the prediction of each human's goal in that leaf. The structure depends only on the goals per human in
branch order (:attr:`~contingency.multi.tree.NestedTree.shape`); built once per shape and configuration.
Path predictions ("path": one pose sequence per slot) or set predictions ("set", ``cfg.set_capsules`` = M
capsules per slot, each grown by its inflation: the occupancy cover of every likely human of that goal);
cost, dynamics, bounds and road limits are the single-human tree's.
"""
from __future__ import annotations

from typing import Any, Sequence

import casadi as ca
import numpy as np

from contingency.planners.contingency.config import ContingencyConfig
from contingency.multi.tree import tree_parents
from contingency.planners.contingency.nlp import _TreeNLP

__all__ = ["NestedTreeNLP", "nested_nlp_for"]


class NestedTreeNLP(_TreeNLP):
    """The parametric NLP of a nested tree with ``shape`` goals per human (branch order), built once.

    Decision blocks: states (4, N) per leaf, U0 (2, N) (the root leaf's controls), V_l (2, N) per other leaf,
    slack (L, N). Parameters: x0 (4,), u_prev (2,), one prediction (3, N+1) per (level, goal) slot (level-major),
    the leaf weights (L,), the share masks (L, N+1) (row l: 1 where leaf l's state k is its parent's).
    """

    def __init__(self, cfg: ContingencyConfig, shape: Sequence[int]) -> None:
        self.shape = tuple(int(k) for k in shape)
        if not self.shape or any(k < 1 for k in self.shape):
            raise ValueError(f"shape must be >= 1 goals per human, got {shape}")
        self.combos, self.parents = tree_parents(self.shape)
        self.slot = [sum(self.shape[:pos]) for pos in range(len(self.shape))]  # first slot of each level
        super().__init__(cfg)

    def _variables(self, cfg: ContingencyConfig) -> None:
        N, L = cfg.horizon_steps, len(self.combos)
        v = self._common(cfg, N)
        opti = v.opti
        self.N, self.K = N, L
        self.compact = True
        v.Xv = [opti.variable(4, N) for _ in range(L)]
        v.U0 = opti.variable(2, N)
        v.D = [opti.variable(2, N) for _ in range(L - 1)]  # V_l of leaves 1..L-1
        v.S = opti.variable(L, N)
        v.x0, v.u_prev = opti.parameter(4), opti.parameter(2)
        v.M = max(1, cfg.set_capsules)  # capsules per (level, goal) slot (1: the path prediction)
        v.pred = [opti.parameter(3, N + 1) for _ in range(sum(self.shape) * v.M)]  # slot-major
        v.infl = [opti.parameter(1, N + 1) for _ in range(sum(self.shape) * cfg.set_capsules)]  # set form (m)
        v.wts = opti.parameter(L)
        v.shared = opti.parameter(L, N + 1)
        v.U = [v.U0]
        for l in range(1, L):
            m = ca.repmat(v.shared[l, 1:], 2, 1)  # control k shared iff state k+1 is
            v.U.append(m * v.U[self.parents[l]] + (1 - m) * v.D[l - 1])
        v.X = [ca.horzcat(v.x0, Xg) for Xg in v.Xv]

    def _branch_offset(self, g: int) -> tuple[Any, Any]:
        """Leaf g's mask and its controls' block less its parent's controls (pulled together where masked)."""
        v = self._w
        return v.shared[g, 1:], v.D[g - 1] - v.U[self.parents[g]]

    def _collisions(self, cfg: ContingencyConfig) -> None:
        """Every leaf's states against the prediction of each human's goal in that leaf (the single-human
        tree's rows), one slack row per leaf."""
        v = self._w
        for l, combo in enumerate(self.combos):
            rx, ry, rpsi = (v.Xv[l][i, :] for i in range(3))
            slots = [self.slot[pos] + g for pos, g in enumerate(combo)]
            if cfg.set_capsules:  # each human's M capsules, each grown by its inflation
                for j in slots:
                    for m in range(v.M):
                        self._capsule_rows(j * v.M + m, v.S[l, :], rx, ry, rpsi)
                continue
            self._path_rows(cfg, [v.pred[j] for j in slots], v.S[l, :], rx, ry, rpsi)

    # ---------------------------------------------------------------- numpy twins
    def pack_params(self, x0: np.ndarray, u_prev: np.ndarray, preds: Sequence[np.ndarray], w: np.ndarray,
                    shared: np.ndarray, inflation: Sequence[np.ndarray] = ()) -> np.ndarray:
        """The parameter vector: predictions (N+1, 3) per slot (level-major), weights (L,), masks (L, N+1)."""
        shared = np.asarray(shared, dtype=float).reshape(self.K, self.N + 1)
        infl = [np.asarray(r, float).ravel() for r in inflation]
        if not self._p_numpy:
            return np.array(self.pack_p(x0, u_prev, *[np.asarray(q).T for q in preds], w, shared,
                                        *[r[None, :] for r in infl])).ravel()
        return np.concatenate([np.asarray(x0, float).ravel(), np.asarray(u_prev, float).ravel(),
                               *[np.asarray(q, float).ravel() for q in preds], np.asarray(w, float).ravel(),
                               shared.ravel(order="F"), *infl])

    def controls(self, U0: np.ndarray, Ds: Sequence[np.ndarray], masks: np.ndarray) -> list[np.ndarray]:
        """Every leaf's controls (2, N) as the NLP computes them (``masks`` (L, N+1))."""
        U = [U0]
        for l in range(1, self.K):
            m = masks[l, 1:]
            U.append(m * U[self.parents[l]] + (1 - m) * Ds[l - 1])
        return U

    def merge_shared(self, xvec: np.ndarray, share: Sequence[int]) -> np.ndarray:
        """``xvec`` with each leaf's first ``share[l]`` states replaced by its parent's (parents first: the
        copies agree up to the dynamics' residuals)."""
        out = np.array(xvec, dtype=float)
        for l in range(1, self.K):
            k = int(min(share[l], self.N))
            if k > 0:
                a, p = self.offsets[l], self.offsets[self.parents[l]]
                out[a:a + 4 * k] = out[p:p + 4 * k]
        return out


_CACHE: dict[tuple, NestedTreeNLP] = {}


def nested_nlp_for(cfg: ContingencyConfig, shape: Sequence[int]) -> NestedTreeNLP:
    """The nested NLP of ``cfg`` and ``shape``, built once per process."""
    key = (cfg.nlp_key(), tuple(int(k) for k in shape))
    if key not in _CACHE:
        _CACHE[key] = NestedTreeNLP(cfg, shape)
    return _CACHE[key]
