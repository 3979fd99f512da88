"""Analysis questions: target sets ``l(z) <= 0``, admissible controls ``U^t(x)``, human strategy."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from .learners import BayesLearner
from .system import JointSystem

STRATEGIES = ("min", "max")
ON_EMPTY = ("error", "most-likely")


def _check_unit(name: str, v: float, open_lo: bool = False, open_hi: bool = False) -> float:
    v = float(v)
    ok = np.isfinite(v) and (v > 0 if open_lo else v >= 0) and (v < 1 if open_hi else v <= 1)
    if not ok:
        lo, hi = ("(" if open_lo else "["), (")" if open_hi else "]")
        raise ValueError(f"{name} must lie in {lo}0, 1{hi}, got {v}")
    return v


# ---- targets ---------------------------------------------------------------------------------------
class Target:
    """``l(z)``: non-positive exactly on the target set."""

    def __call__(self, z: np.ndarray, system: JointSystem) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def describe(self) -> dict:
        return {"type": type(self).__name__}


@dataclass(frozen=True)
class BeliefTarget(Target):
    """``b(theta_hypothesis) >= confidence`` (a Bayes learner is required)."""

    hypothesis: int
    confidence: float

    def __post_init__(self) -> None:
        _check_unit("confidence", self.confidence)

    def __call__(self, z, system):
        if not isinstance(system.learner, BayesLearner):
            raise ValueError("BeliefTarget needs a system whose learner is a BayesLearner")
        if not 0 <= self.hypothesis < system.learner.n_hypotheses:
            raise ValueError(f"hypothesis must be in [0, {system.learner.n_hypotheses - 1}], got {self.hypothesis}")
        return system.learner.margin(z[:, system.state_dim :], self.hypothesis, self.confidence)

    def describe(self):
        return {"type": "BeliefTarget", "hypothesis": int(self.hypothesis), "confidence": float(self.confidence)}


@dataclass(frozen=True)
class BallTarget(Target):
    """``|estimate - center| <= radius`` (Euclidean, in estimate coordinates)."""

    center: tuple
    radius: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.radius) and self.radius >= 0):
            raise ValueError(f"radius must be a finite number >= 0, got {self.radius}")
        if not np.all(np.isfinite(np.asarray(self.center, dtype=float))):
            raise ValueError("center must be finite")

    def __call__(self, z, system):
        e = z[:, system.state_dim :]
        c = np.atleast_1d(np.asarray(self.center, dtype=np.float64))
        if c.shape != (e.shape[1],):
            raise ValueError(f"center must have {e.shape[1]} entries, got {c.shape}")
        return np.linalg.norm(e - c, axis=1) - self.radius

    def describe(self):
        return {"type": "BallTarget", "center": [float(c) for c in np.atleast_1d(self.center)], "radius": float(self.radius)}


@dataclass(frozen=True)
class FunctionTarget(Target):
    """Any user ``l(z)`` (vectorised over rows of ``z``), ``<= 0`` inside the target."""

    fn: Callable[[np.ndarray], np.ndarray]
    name: str = "function"

    def __call__(self, z, system):
        out = np.asarray(self.fn(z), dtype=np.float64).reshape(-1)
        if out.shape != (z.shape[0],):
            raise ValueError(f"target function {self.name!r} must return shape ({z.shape[0]},), got {out.shape}")
        if np.any(np.isnan(out)):
            raise ValueError(f"target function {self.name!r} returned NaN")
        return out

    def describe(self):
        return {"type": "FunctionTarget", "name": self.name}


# ---- control sets -----------------------------------------------------------------------------------
class ControlSet:
    """``U^t(x)`` as a boolean mask (N, n_controls) over physical states."""

    def mask(self, x: np.ndarray, system: JointSystem) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def describe(self) -> dict:
        return {"type": type(self).__name__}


@dataclass(frozen=True)
class AllControls(ControlSet):
    """Every physically available control."""

    def mask(self, x, system):
        return system.available_mask(x)

    def describe(self):
        return {"type": "AllControls"}


@dataclass(frozen=True)
class LikelyControls(ControlSet):
    """``{u : P(u | x; theta_hypothesis) >= delta}`` (``inclusive=True``) or ``> delta`` (``False``).

    ``snap_axes``: physical axes on which to evaluate the set at the nearest node instead of at
    ``x`` itself, making ``U^t`` piecewise constant over grid cells. A hard threshold on a smooth
    likelihood makes the worst-case TTL discontinuous in ``x`` (an adversary can hide on slivers
    thinner than a cell where ``P`` is just above ``delta``); snapping gives the grid solve and exact
    rollouts the same admissible sets.
    """

    hypothesis: int
    delta: float
    inclusive: bool = True
    snap_axes: Optional[tuple] = None

    def __post_init__(self) -> None:
        _check_unit("control threshold delta", self.delta)

    def _at(self, x):
        if self.snap_axes is None:
            return x
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        if x.shape[1] != len(self.snap_axes):
            raise ValueError(f"snap_axes has {len(self.snap_axes)} axes but x has {x.shape[1]} columns")
        return np.column_stack([a.lo + a.spacing * a.stencil(x[:, k], "nearest")[0]
                                for k, a in enumerate(self.snap_axes)])

    def mask(self, x, system, probabilities=None):
        """``probabilities``: ``system.probabilities(x)`` if already computed (used only without snapping)."""
        p = system.probabilities(self._at(x)) if probabilities is None or self.snap_axes is not None else probabilities
        if not 0 <= self.hypothesis < p.shape[2]:
            raise ValueError(f"hypothesis must be in [0, {p.shape[2] - 1}], got {self.hypothesis}")
        pk = p[:, :, self.hypothesis]
        m = pk >= self.delta if self.inclusive else pk > self.delta
        return m & system.available_mask(x)

    def most_likely(self, x, system):
        return np.argmax(system.probabilities(self._at(x))[:, :, self.hypothesis], axis=1)

    def describe(self):
        return {"type": "LikelyControls", "hypothesis": int(self.hypothesis), "delta": float(self.delta),
                "inclusive": bool(self.inclusive),
                "snap_axes": None if self.snap_axes is None else [a.to_dict() for a in self.snap_axes]}


@dataclass(frozen=True)
class MaskControls(ControlSet):
    """A user mask ``fn(x) -> (N, n_controls) bool``."""

    fn: Callable[[np.ndarray], np.ndarray]
    name: str = "mask"

    def mask(self, x, system):
        m = np.asarray(self.fn(x), dtype=bool)
        if m.shape != (x.shape[0], system.n_controls):
            raise ValueError(f"control mask {self.name!r} must return shape ({x.shape[0]}, {system.n_controls}), got {m.shape}")
        return m & system.available_mask(x)

    def describe(self):
        return {"type": "MaskControls", "name": self.name}


@dataclass(frozen=True)
class Query:
    """One analysis question.

    strategy: ``"min"`` (cooperative human, best case) or ``"max"`` (adversarial human, worst case).
    on_empty: what a state with an empty admissible set does: ``"error"`` (raise, naming how many
      states) or ``"most-likely"`` (the model's most likely control under the analysed hypothesis).
    """

    target: Target
    controls: ControlSet = field(default_factory=AllControls)
    strategy: str = "min"
    on_empty: str = "error"

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy must be one of {STRATEGIES}, got {self.strategy!r}")
        if self.on_empty not in ON_EMPTY:
            raise ValueError(f"on_empty must be one of {ON_EMPTY}, got {self.on_empty!r}")

    def admissible(self, x: np.ndarray, system: JointSystem, probabilities=None) -> np.ndarray:
        """Admissible mask at physical states ``x`` with the empty-set rule applied (``probabilities``:
        ``system.probabilities(x)`` if the caller has it, to avoid a second evaluation)."""
        if probabilities is not None and isinstance(self.controls, LikelyControls):
            m = self.controls.mask(x, system, probabilities)
        else:
            m = self.controls.mask(x, system)
        empty = ~m.any(axis=1)
        if np.any(empty):
            if self.on_empty == "error" or not isinstance(self.controls, LikelyControls):
                raise ValueError(
                    f"the admissible control set U^t(x) is empty at {int(empty.sum())} of {len(empty)} physical states "
                    f"(first at x={np.round(x[np.argmax(empty)], 4).tolist()}); lower the control threshold or use "
                    f"on_empty='most-likely'"
                )
            best = self.controls.most_likely(x[empty], system)
            m[np.flatnonzero(empty), best] = True
        return m

    def describe(self) -> dict:
        return {"target": self.target.describe(), "controls": self.controls.describe(),
                "strategy": self.strategy, "on_empty": self.on_empty}
