"""The intersection analysis of a human on any of highway-env's four approaches, by rotating the frame.

highway-env's ``intersection-v0`` builds its road from one corner rotated by k quarter turns, k = 0..3,
with the matrix ``[[cos, -sin], [sin, cos]]`` in its frame (x right, y down, heading clockwise on
screen), so its road is exactly invariant under those rotations. The ``highway`` presets analyse the
human coming from the **north** (start (-2, -25), heading pi/2). A human on approach k is that human
rotated by k quarter turns: its state in the world frame is ``R_k x`` (x, y rotated, heading + k pi/2),
its goals are the north goals rotated, and its TTL at a world state ``x_w`` is the north analysis'
TTL at ``R_k^-1 x_w`` with the same belief. The quarter turns of (x, y) are swaps and negations (exact
in floating point); headings are shifted by k pi/2 and wrapped to [0, 2 pi).

So one Q table and one grid (the north preset's, cached once) serve every approach, and the rotated
analysis on the north approach is the original one (k = 0 is the identity: the same arrays). Approaches
(:data:`APPROACHES`): ``north`` (k = 0), ``east`` (1: start (25, -2), heading pi), ``south`` (2: start
(2, 25), heading 3 pi / 2), ``west`` (3: start (-25, 2), heading 0).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

__all__ = ["APPROACHES", "quarter_turns", "to_world", "to_approach", "ApproachModel", "ApproachOracle",
           "approach_model"]

APPROACHES = {"north": 0, "east": 1, "south": 2, "west": 3}
"""Approach name -> quarter turns k of the north analysis (highway-env frame)."""
_TWO_PI = 2.0 * math.pi
_FRAMES = ("highway-env",)


def quarter_turns(approach: str) -> int:
    """The quarter turns of ``approach`` (ValueError naming the allowed names)."""
    if approach not in APPROACHES:
        raise ValueError(f"approach must be one of {', '.join(APPROACHES)}, got {approach!r}")
    return APPROACHES[approach]


def _rotate(x: np.ndarray, k: int) -> np.ndarray:
    """Poses (..., 3) rotated by k quarter turns (exact in x, y; heading + k pi/2 in [0, 2 pi))."""
    x = np.asarray(x, dtype=float)
    k %= 4
    if k == 0:
        return x
    px, py, h = x[..., 0], x[..., 1], x[..., 2]
    if k == 1:
        nx, ny = -py, px
    elif k == 2:
        nx, ny = -px, -py
    else:
        nx, ny = py, -px
    nh = np.mod(h + k * (math.pi / 2), _TWO_PI)
    return np.stack([nx + 0.0, ny + 0.0, nh], axis=-1)  # + 0.0: no negative zeros


def to_world(x: Any, k: int) -> np.ndarray:
    """North-approach poses (..., 3) (x m, y m, heading rad) -> the world poses of approach k."""
    return _rotate(x, k)


def to_approach(x: Any, k: int) -> np.ndarray:
    """World poses (..., 3) -> the north-approach poses the analysis of approach k reads."""
    return _rotate(x, -k)


@dataclass(frozen=True)
class ApproachModel:
    """A human on ``approach``: the north model (``base``, an
    :class:`~reach.scenarios.intersection.IntersectionModel` of a highway-env preset) in the world frame.

    The driving contract (``dt``, ``speed``, ``turn_rates``, ``goal_names``, ``step``, ``likelihood``) takes
    and returns world poses; ``start`` and ``goals`` are world poses. The TTL analysis runs in the north
    frame: :meth:`joint_state` maps a world pose there, and :class:`ApproachOracle` answers at world poses.
    """

    base: Any
    approach: str = "north"

    def __post_init__(self) -> None:
        quarter_turns(self.approach)
        frame = getattr(getattr(self.base, "config", None), "frame", None)
        if frame not in _FRAMES:
            raise ValueError(f"approaches rotate highway-env's intersection (presets highway, highway-3way); "
                             f"the model's frame is {frame!r}")
        if self.base.config.controls_at != "state" and self.k:
            raise ValueError("a rotated approach needs U^t at the exact state (controls_at='state'): the "
                             "nearest-node set snaps to the north grid's nodes")

    @property
    def k(self) -> int:
        return APPROACHES[self.approach]

    @property
    def config(self) -> Any:
        """The north analysis' configuration (its frame; see :attr:`start`, :attr:`goals` for world poses)."""
        return self.base.config

    @property
    def dt(self) -> float:
        return self.base.dt

    @property
    def speed(self) -> float:
        return self.base.speed

    @property
    def turn_rates(self) -> np.ndarray:
        return self.base.turn_rates

    @property
    def goal_names(self) -> tuple[str, ...]:
        return self.base.goal_names

    @property
    def start(self) -> tuple[float, float, float]:
        """The lane start of this approach (world pose)."""
        return tuple(float(v) for v in to_world(self.base.config.start, self.k))

    @property
    def goals(self) -> dict[str, tuple[float, float, float]]:
        """Each goal's centre and heading (world pose) by name."""
        return {g.name: tuple(float(v) for v in to_world((g.x, g.y, g.heading), self.k)) for g in self.base.config.goals}

    def step(self, x: np.ndarray, u) -> np.ndarray:
        """Next world poses under control index ``u`` (the north dynamics, rotated)."""
        return to_world(self.base.step(to_approach(np.atleast_2d(x), self.k), u), self.k)

    def likelihood(self, x: np.ndarray) -> np.ndarray:
        """``(N, n_controls, K)`` = ``P(u | x; g)`` at world poses (rotation keeps the controls: a turn rate
        is the same turn on every approach)."""
        return self.base.likelihood(to_approach(np.atleast_2d(x), self.k))

    def in_goal(self, x: np.ndarray, goal: int) -> np.ndarray:
        """Whether world poses lie in goal ``goal``'s region."""
        return self.base.human.in_goal(to_approach(np.atleast_2d(x), self.k), goal)

    def estimate(self, prior: Any) -> np.ndarray:
        return self.base.estimate(prior)

    def joint_state(self, x_world: Sequence[float], prior: Any) -> np.ndarray:
        """The north analysis' joint state of world pose ``x_world`` and belief ``prior``."""
        return self.base.joint_state(to_approach(np.asarray(x_world, dtype=float), self.k), prior)


def approach_model(base: Any, approach: str) -> ApproachModel:
    """:class:`ApproachModel` of ``base`` (a north-approach highway-env model) on ``approach``."""
    return ApproachModel(base, approach)


@dataclass
class ApproachOracle:
    """A :class:`~reach.scenarios.intersection.TTLOracle` of the north model, asked at world poses of
    ``approach``: every answer is the north oracle's at the rotated-back pose (the same numbers)."""

    oracle: Any
    approach: str = "north"

    def __post_init__(self) -> None:
        self.k = quarter_turns(self.approach)

    @property
    def model(self) -> ApproachModel:
        return ApproachModel(self.oracle.model, self.approach)

    def _x(self, x_h: Sequence[float]) -> list[float]:
        return [float(v) for v in to_approach(np.asarray(x_h, dtype=float), self.k)]

    def ttl_s(self, x_h: Sequence[float], b: Any) -> dict:
        return self.oracle.ttl_s(self._x(x_h), b)

    def exact_ttl_s(self, x_h: Sequence[float], b: Any) -> dict:
        return self.oracle.exact_ttl_s(self._x(x_h), b)

    def ttl_bounds_s(self, x_h: Sequence[float], b: Any) -> dict:
        return self.oracle.ttl_bounds_s(self._x(x_h), b)

    def grid_ttl_s(self, x_h: Sequence[float], b: Any) -> dict:
        return self.oracle.grid_ttl_s(self._x(x_h), b)

    def branch_time_s(self, x_h: Sequence[float], b: Any) -> float:
        return self.oracle.branch_time_s(self._x(x_h), b)

    def branch_time_bounded_s(self, x_h: Sequence[float], b: Any, max_nodes: int) -> Any:
        return self.oracle.branch_time_bounded_s(self._x(x_h), b, max_nodes)

    def best_action(self, goal: int, x_h: Sequence[float], b: Any, step: int = 0) -> int:
        return self.oracle.best_action(goal, self._x(x_h), b, step)
