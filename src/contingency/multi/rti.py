"""Real-time iterations of the nested tree (``ContingencyConfig(solver="rti")`` for several humans): the
single-human chain of :mod:`contingency.planners.contingency.rti` with the nested tree's hooks.

Stage state: every leaf's robot state and previous control; stage control: the root leaf's control U0 and
each other leaf's own block V_l, leaf l applying ``m_l U_parent(l) + (1 - m_l) V_l`` (exactly its parent's
where its mask says shared: every copy of a shared segment is the same trajectory). Leaf l keeps clear of
the path prediction of each human's goal in that leaf. The parameter vector is the nested tree NLP's
(:meth:`~contingency.multi.nlp.NestedTreeNLP.pack_params`, path predictions), so one chain serves every
branch step of its shape. The SQP steps, the QP solvers, the checks on the tree NLP and the fallbacks are the
single-human ones.
"""
from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from contingency.multi.nlp import NestedTreeNLP
from contingency.multi.tree_qp import TreeQP
from contingency.planners.contingency.config import ContingencyConfig
from contingency.planners.contingency.rti import _RTI, _ChainQP, _rti_for

__all__ = ["NestedChainQP", "nested_rti_for"]


class NestedChainQP(_ChainQP):
    """The chain of a :class:`NestedTreeNLP` (path predictions; see the module docstring)."""

    def __init__(self, cfg: ContingencyConfig, nlp: NestedTreeNLP, qp_solver: str = "hpipm") -> None:
        if cfg.set_capsules:
            raise ValueError("real-time iterations of the nested tree need path predictions (set_capsules=0), "
                             f"got set_capsules={cfg.set_capsules}")
        self.cfg, self.nlp, self.N, self.K = cfg, nlp, cfg.horizon_steps, nlp.K
        self._probe_layout()
        self._tree_qp: TreeQP | None = None
        self.tree_qp_fallbacks = 0  #: QPs the tree interior point did not finish (the chain QP solved them)
        super().__init__(cfg, nlp, qp_solver)

    def _probe_layout(self) -> None:
        """Where each parameter lands in the NLP's vector: ``pack_params`` of distinct values, read back
        (Opti leaves out parameters no expression uses, e.g. the masks of a one-leaf tree: index -1)."""
        N, L, S = self.N, self.K, sum(self.nlp.shape)
        x0, up = np.arange(1, 5), np.arange(5, 7)
        preds = [7 + 3 * (N + 1) * j + np.arange(3 * (N + 1)).reshape(N + 1, 3) for j in range(S)]
        o = 7 + 3 * (N + 1) * S
        w = o + np.arange(L)
        shared = o + L + np.arange(L * (N + 1)).reshape(L, N + 1)
        p = self.nlp.pack_params(x0, up, preds, w, shared)
        pos = np.full(int(shared.max()) + 1, -1)
        pos[np.round(p).astype(int)] = np.arange(len(p))
        self._n_p = len(p)
        self._ix = {"x0": pos[x0], "u_prev": pos[up], "pred": [pos[q.T] for q in preds], "w": pos[w],
                    "shared": pos[shared]}

    def _n_params(self) -> int:
        return self._n_p

    def _tree(self) -> tuple[list[int], list[list[int]]]:
        nlp = self.nlp
        return list(nlp.parents), [[nlp.slot[pos] + g for pos, g in enumerate(c)] for c in nlp.combos]

    @staticmethod
    def _take(p: Any, ix: np.ndarray) -> Any:
        """The entries ``ix`` (any shape; -1: absent, 0) of parameter symbol ``p`` as an SX of that shape."""
        out = ca.SX(*ix.reshape(ix.shape[0], -1).shape)
        for (r, c), i in np.ndenumerate(ix.reshape(ix.shape[0], -1)):
            if i >= 0:
                out[r, c] = p[int(i)]
        return out

    def _params(self, p: ca.SX) -> dict[str, Any]:
        ix, N = self._ix, self.N
        shared = self._take(p, ix["shared"])  # (L, N+1)
        return {"x0": self._take(p, ix["x0"]), "u_prev": self._take(p, ix["u_prev"]),
                "pred": [self._take(p, q) for q in ix["pred"]], "w": self._take(p, ix["w"]),
                "m": [shared[:, k + 1] for k in range(N)]}

    def _mask(self, mk: Any, g: int) -> Any:
        return mk[g]

    def direction(self, w: np.ndarray, p: np.ndarray, damping: float = 0.0) -> tuple[np.ndarray | None, bool, int]:
        """The SQP step's direction by the tree QP (``rti_qp="riccati"``, :mod:`contingency.multi.tree_qp`);
        where its interior point does not finish, the chain QP's solver (and its fallback) as with one human."""
        if self.cfg.rti_qp != "riccati":
            return super().direction(w, p, damping)
        if self._tree_qp is None:
            self._tree_qp = TreeQP(self)
        H, grad, A, g = self.qp_data(w, p)
        if damping > 0.0:
            H = H.copy()
            H[self.h_diag] += damping
        lbx, ubx = self.lbw - w, self.ubw - w
        z0 = self._z(0)
        lbx[z0] = 0.0
        ubx[z0] = 0.0
        dw, status, iters = self._tree_qp.solve(H, grad, A, self.lbg - g, self.ubg - g, lbx, ubx, w,
                                                self.control_masks(p))
        if status == 0 and np.all(np.isfinite(dw)):
            self.qp_status = 0
            return dw, True, iters
        self.tree_qp_fallbacks += 1
        return super().direction(w, p, damping)

    def control_masks(self, p: np.ndarray) -> np.ndarray:
        ix = self._ix["shared"]
        return np.where(ix >= 0, np.asarray(p, dtype=float)[np.maximum(ix, 0)], 0.0)[:, 1:]


def nested_rti_for(cfg: ContingencyConfig, nlp: NestedTreeNLP) -> _RTI:
    """The real-time-iteration solver of nested tree NLP ``nlp`` (built once per process and shape)."""
    return _rti_for(cfg, nlp, NestedChainQP)

