"""Learning dynamics ``e' = f_L(e, x, u)``: how the robot's estimate moves with each observation.

All learners are vectorised: ``e`` is ``(N, estimate_dim)``, ``x`` is ``(N, state_dim)``, ``u`` is
``(N,)`` integer control indices (or one int for all rows).

* :class:`BayesLearner` keeps a belief over ``K`` hypotheses. Coordinates:
  ``"prob"``: ``e = (b_1, ..., b_{K-1})`` (the paper's and the reference's choice);
  ``"logodds"``: ``e_k = log(b_k / b_K)``, where the Bayes update is the additive shift
  ``log P(u|x,theta_k) - log P(u|x,theta_K)``, independent of the belief, so a uniform log-odds axis
  interpolates it with the same weights at every node (more accurate per node than ``"prob"``).
* :class:`FunctionLearner` wraps a user function (e.g. a gradient step on reward weights).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

LikelihoodFn = Callable[[np.ndarray], np.ndarray]
COORDS = ("prob", "logodds")
_TINY = 1e-300


def _as_controls(u, n: int) -> np.ndarray:
    u = np.asarray(u)
    if u.ndim == 0:
        return np.full(n, int(u), dtype=np.int64)
    if u.shape != (n,):
        raise ValueError(f"controls u must be an int or shape ({n},), got shape {u.shape}")
    return u.astype(np.int64)


class Learner:
    """Base class: ``update(e, x, u) -> e'``."""

    estimate_dim: int = 1

    def update(self, e: np.ndarray, x: np.ndarray, u) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def describe(self) -> dict:
        return {"type": type(self).__name__, "estimate_dim": self.estimate_dim}


@dataclass
class BayesLearner(Learner):
    """Bayesian belief over ``n_hypotheses`` parameters with likelihood ``P(u | x; theta_k)``.

    ``likelihood(x)`` must return ``(N, n_controls, n_hypotheses)`` probabilities.
    ``clip`` (prob coordinates only): after each update the belief coordinates are clipped into
    ``[clip[0], clip[1]]`` (the reference clips b(g1) to its second-lowest/highest grid node).
    """

    likelihood: LikelihoodFn
    n_hypotheses: int = 2
    coords: str = "logodds"
    clip: Optional[tuple[float, float]] = None
    estimate_dim: int = field(init=False)

    def __post_init__(self) -> None:
        if self.coords not in COORDS:
            raise ValueError(f"BayesLearner.coords must be one of {COORDS}, got {self.coords!r}")
        if int(self.n_hypotheses) != self.n_hypotheses or self.n_hypotheses < 2:
            raise ValueError(f"BayesLearner.n_hypotheses must be an integer >= 2, got {self.n_hypotheses}")
        if self.clip is not None:
            lo, hi = self.clip
            if self.coords != "prob" or not 0.0 <= lo < hi <= 1.0:
                raise ValueError("BayesLearner.clip needs coords='prob' and 0 <= lo < hi <= 1")
        self.estimate_dim = self.n_hypotheses - 1

    # ---- coordinates --------------------------------------------------------------------------
    def from_belief(self, b: np.ndarray) -> np.ndarray:
        """Estimate coordinates of beliefs ``b`` (N, K) (or (K,)); entries must lie in (0, 1) (log-odds: > 0,
        and an entry that rounds to 1.0 is allowed where the others are positive)."""
        b = np.atleast_2d(np.asarray(b, dtype=np.float64))
        if b.shape[1] == self.n_hypotheses - 1:
            b = np.concatenate([b, 1.0 - b.sum(axis=1, keepdims=True)], axis=1)
        if b.shape[1] != self.n_hypotheses:
            raise ValueError(f"belief must have {self.n_hypotheses} (or {self.n_hypotheses - 1}) entries, got {b.shape[1]}")
        # log-odds: any positive belief is exact, also one that rounds to 1.0 beside a 1e-300 (prob: open (0, 1))
        if not np.all(np.isfinite(b)) or np.any(b <= 0.0) or np.any(b > 1.0) or (self.coords == "prob"
                                                                                 and np.any(b >= 1.0)):
            raise ValueError(f"prior/belief entries must lie in the open interval (0, 1), got {b.tolist()}")
        if np.any(np.abs(b.sum(axis=1) - 1.0) > 1e-9):
            raise ValueError("belief entries must sum to 1")
        if self.coords == "prob":
            return b[:, :-1].copy()
        return np.log(b[:, :-1]) - np.log(b[:, -1:])

    def to_belief(self, e: np.ndarray) -> np.ndarray:
        """Full belief (N, K) from estimate coordinates (N, K-1)."""
        e = np.atleast_2d(np.asarray(e, dtype=np.float64))
        if self.coords == "prob":
            return np.concatenate([e, 1.0 - e.sum(axis=1, keepdims=True)], axis=1)
        z = np.concatenate([e, np.zeros((e.shape[0], 1))], axis=1)
        z -= z.max(axis=1, keepdims=True)
        p = np.exp(z)
        return p / p.sum(axis=1, keepdims=True)

    def margin(self, e: np.ndarray, hypothesis: int, confidence: float) -> np.ndarray:
        """A function that is ``<= 0`` exactly where ``b(hypothesis) >= confidence``.

        With two hypotheses it is affine in the coordinates (so interpolation is exact for it).
        """
        e = np.atleast_2d(np.asarray(e, dtype=np.float64))
        k = int(hypothesis)
        if self.n_hypotheses == 2:
            if self.coords == "prob":
                return (confidence - e[:, 0]) if k == 0 else (e[:, 0] - (1.0 - confidence))
            if not 0 < confidence < 1:  # b >= 0 always holds, b >= 1 never (finite log-odds): finite margins
                return np.full(e.shape[0], -1.0 if confidence <= 0 else 1.0)
            logit = np.log(confidence) - np.log1p(-confidence)
            return (logit - e[:, 0]) if k == 0 else (e[:, 0] + logit)
        return confidence - self.to_belief(e)[:, k]

    # ---- dynamics -----------------------------------------------------------------------------
    def _checked_likelihood(self, x: np.ndarray) -> np.ndarray:
        p = np.asarray(self.likelihood(x), dtype=np.float64)
        if p.ndim != 3 or p.shape[0] != x.shape[0] or p.shape[2] != self.n_hypotheses:
            raise ValueError(
                f"likelihood(x) must return shape (N, n_controls, {self.n_hypotheses}); got {p.shape} for N={x.shape[0]}"
            )
        return p

    def _apply(self, e: np.ndarray, pu: np.ndarray) -> np.ndarray:
        """Posterior coordinates from prior coordinates ``e`` and observed-control likelihoods ``pu`` (N, K)."""
        if self.coords == "logodds":
            lp = np.log(np.maximum(pu, _TINY))
            return e + (lp[:, :-1] - lp[:, -1:])
        b = self.to_belief(e)
        post = pu * b
        z = post.sum(axis=1, keepdims=True)
        # An observation impossible under every hypothesis leaves the belief unchanged.
        post = np.where(z > 0, post / np.where(z > 0, z, 1.0), b)
        out = post[:, :-1]
        if self.clip is not None:
            out = np.clip(out, self.clip[0], self.clip[1])
        return out

    def update(self, e: np.ndarray, x: np.ndarray, u) -> np.ndarray:
        """One Bayes step ``b'_k ∝ P(u | x; theta_k) b_k`` in the learner's coordinates."""
        e = np.atleast_2d(np.asarray(e, dtype=np.float64))
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        n = e.shape[0]
        u = _as_controls(u, n)
        p = self._checked_likelihood(x)
        if np.any(u < 0) or np.any(u >= p.shape[1]):
            raise ValueError(
                f"control index out of range for the likelihood's {p.shape[1]} controls (got {int(u.min())}..{int(u.max())})"
            )
        if p.shape[0] != n:
            raise ValueError(f"x has {p.shape[0]} rows but e has {n}")
        return self._apply(e, p[np.arange(n), u, :])

    def update_likelihood(self, e: np.ndarray, pu: np.ndarray) -> np.ndarray:
        """One Bayes step ``b'_k ∝ pu_k b_k`` from observation likelihoods ``pu`` (N, K) given directly
        (e.g. a mixture over controls when the observed control is uncertain); with ``pu`` equal to
        ``P(u | x; theta_k)`` of one control it is exactly :meth:`update`."""
        e = np.atleast_2d(np.asarray(e, dtype=np.float64))
        pu = np.atleast_2d(np.asarray(pu, dtype=np.float64))
        if pu.shape != (e.shape[0], self.n_hypotheses):
            raise ValueError(f"pu must have shape ({e.shape[0]}, {self.n_hypotheses}), got {pu.shape}")
        if not np.all(np.isfinite(pu)) or np.any(pu < 0):
            raise ValueError("pu must hold finite likelihoods >= 0")
        return self._apply(e, pu)

    def describe(self) -> dict:
        return {"type": "BayesLearner", "n_hypotheses": self.n_hypotheses, "coords": self.coords,
                "clip": list(self.clip) if self.clip else None}


@dataclass
class FunctionLearner(Learner):
    """A learner defined by a vectorised user function ``fn(e (N,d_e), x (N,d_x), u (N,)) -> e' (N,d_e)``."""

    fn: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
    estimate_dim: int = 1
    name: str = "function"

    def update(self, e: np.ndarray, x: np.ndarray, u) -> np.ndarray:
        e = np.atleast_2d(np.asarray(e, dtype=np.float64))
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        u = _as_controls(u, e.shape[0])
        out = np.asarray(self.fn(e, x, u), dtype=np.float64)
        if out.ndim == 1 and self.estimate_dim == 1:
            out = out[:, None]
        if out.shape != e.shape:
            raise ValueError(f"learner function {self.name!r} must return shape {e.shape}, got {out.shape}")
        return out

    def describe(self) -> dict:
        return {"type": "FunctionLearner", "name": self.name, "estimate_dim": self.estimate_dim}


def clip_belief(b, lo: float = 1e-12, hi: Optional[float] = None) -> np.ndarray:
    """A belief moved strictly inside the simplex: entries clipped to ``[lo, hi]`` (``hi`` default
    ``1 - lo``), then renormalised over the last axis; ``b`` is (K,) or (N, K) probabilities.

    The one place that nudges a saturated float belief (exactly 0 or 1 after a zero-probability
    observation) back inside, for consumers that need the open interval (log-odds coordinates, the
    TTL oracle, planners' weights). Callers keep their own ``lo`` (1e-12 for the oracle, 1e-9 for planners).
    """
    hi = 1.0 - lo if hi is None else hi
    if not (0.0 < lo < hi <= 1.0):
        raise ValueError(f"clip_belief needs 0 < lo < hi <= 1, got lo={lo}, hi={hi}")
    c = np.clip(np.asarray(b, dtype=float), lo, hi)
    return c / c.sum(axis=-1, keepdims=True)
