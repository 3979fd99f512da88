"""The planner interface: what the closed loop calls every control period (nuplan-devkit style).

Frame and units: highway-env's intersection frame (x right, y down, heading from +x towards +y),
metres, seconds, radians. A planner receives a frozen :class:`PlannerInput` and returns a frozen
:class:`PlannerOutput`; :meth:`Planner.plan` (concrete, in this base class) validates nothing beyond
the dataclasses' own checks, times the call and stores the wall time in the diagnostics.

Writing a new planner = subclass :class:`Planner`, implement ``name()`` and ``compute_plan(inp)``,
then ``register_planner("my-name", MyPlanner)``; see :mod:`contingency.planners.baselines` for a
complete 20-line example (``constant-speed``).
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field, replace
from typing import ClassVar, Mapping

import numpy as np

MAX_ABS_COORD = 1.0e4  # [m] positions beyond this are rejected as out of range
MAX_SPEED = 40.0  # [m/s] highway-env's Vehicle.MAX_SPEED
NEG_SPEED_TOL = 1.0e-6  # [m/s] tolerated round-off below zero speed


def _finite_array(name: str, value, shape_desc: str, ndim: int, last: int | None = None) -> np.ndarray:
    arr = np.array(value, dtype=float, copy=True)
    if arr.ndim != ndim or (last is not None and arr.shape[-1] != last) or arr.size == 0:
        raise ValueError(f"{name} must have shape {shape_desc}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN/inf), got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class PlannerInput:
    """Everything a planner may use at one control step.

    time_s: episode time (s, >= 0). robot_state: (4,) [x, y, heading, speed] (m, m, rad, m/s).
    human_history: (k, 3) observed human poses [x, y, heading], oldest first, the last = now.
    belief: (K,) probabilities over the hypotheses in :data:`contingency.road.geometry.HYPOTHESES` order.
    branch_time_s: optional branch time (s, >= 0 or inf) supplied by the caller; when given it
    overrides the planner's own branch-time policy for this call.
    belief_exact: optional (K,) the belief as learnt, before ``belief`` was clipped away from 0 and 1 for the
    optimiser (the TTL branch-time policies read it: a clipped belief would answer a shorter TTL).
    """

    time_s: float
    robot_state: np.ndarray
    human_history: np.ndarray
    belief: np.ndarray
    branch_time_s: float | None = None
    belief_exact: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = float(self.time_s)
        if not np.isfinite(t) or t < 0:
            raise ValueError(f"time_s must be finite and >= 0, got {self.time_s!r}")
        object.__setattr__(self, "time_s", t)
        rs = _finite_array("robot_state", self.robot_state, "(4,) [x, y, heading, speed]", 1, 4)
        if np.any(np.abs(rs[:2]) > MAX_ABS_COORD):
            raise ValueError(f"robot_state position must be within +-{MAX_ABS_COORD} m, got {rs[:2].tolist()}")
        if not (-NEG_SPEED_TOL <= rs[3] <= MAX_SPEED):
            raise ValueError(f"robot_state speed must be in [0, {MAX_SPEED}] m/s, got {rs[3]}")
        object.__setattr__(self, "robot_state", rs)
        hh = _finite_array("human_history", self.human_history, "(k, 3) [x, y, heading]", 2, 3)
        if np.any(np.abs(hh[:, :2]) > MAX_ABS_COORD):
            raise ValueError(f"human_history positions must be within +-{MAX_ABS_COORD} m")
        object.__setattr__(self, "human_history", hh)
        b = _finite_array("belief", self.belief, "(K,)", 1)
        if np.any(b < 0) or np.any(b > 1) or abs(b.sum() - 1.0) > 1e-6:
            raise ValueError(f"belief must be probabilities in [0, 1] summing to 1, got {b.tolist()}")
        object.__setattr__(self, "belief", b)
        if self.belief_exact is not None:
            be = _finite_array("belief_exact", self.belief_exact, "(K,)", 1)
            if be.shape != b.shape or np.any(be < 0) or np.any(be > 1) or abs(be.sum() - 1.0) > 1e-6:
                raise ValueError(f"belief_exact must be {b.size} probabilities in [0, 1] summing to 1, got {be.tolist()}")
            object.__setattr__(self, "belief_exact", be)
        if self.branch_time_s is not None:
            tb = float(self.branch_time_s)
            if np.isnan(tb) or tb < 0:
                raise ValueError(f"branch_time_s must be >= 0 (inf allowed) or None, got {self.branch_time_s!r}")
            object.__setattr__(self, "branch_time_s", tb)

    @property
    def human_state(self) -> np.ndarray:
        """The latest observed human pose (3,)."""
        return self.human_history[-1]


@dataclass(frozen=True)
class Trajectory:
    """States (n+1, 4) [x, y, heading, speed] at ``times_s`` (n+1,) and controls (n, 2)
    [acceleration m/s^2, steering rad] held between consecutive times."""

    times_s: np.ndarray
    states: np.ndarray
    controls: np.ndarray


@dataclass(frozen=True)
class Plan:
    """A contingency tree: ``shared`` from now to the branch point, then one branch per hypothesis
    starting at the shared segment's end state; ``predictions`` = the human poses (n+1, 3) planned
    against, per hypothesis, at the plan's times."""

    shared: Trajectory
    branches: Mapping[str, Trajectory]
    predictions: Mapping[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class PlannerDiagnostics:
    """solve_ms: time inside the solver (ms); wall_ms: the whole ``plan`` call (ms, set by the base);
    status: solver or planner status string; success: the solve met its tolerances; iterations;
    fallback: None, "shared-segment" (rest of the last plan's shared segment) or "brake";
    branch_time_s / k_b: the branch time used and the number of shared control steps."""

    solve_ms: float = 0.0
    wall_ms: float = 0.0
    status: str = "ok"
    success: bool = True
    iterations: int = 0
    fallback: str | None = None
    branch_time_s: float = float("inf")
    k_b: int = 0


@dataclass(frozen=True)
class PlannerOutput:
    """The controls to apply now (m/s^2, rad), the plan (None if the planner has none) and diagnostics."""

    acceleration: float
    steering: float
    plan: Plan | None
    diagnostics: PlannerDiagnostics

    @property
    def control(self) -> np.ndarray:
        return np.array([self.acceleration, self.steering])


class Planner(ABC):
    """Abstract planner. Subclasses implement :meth:`name` and :meth:`compute_plan`;
    :meth:`reset` is called at the start of every episode. ``returns_contingency_plan`` declares whether
    ``compute_plan`` returns a contingency :class:`Plan` (commit execution needs one): ``True``, ``False``
    (commit execution refuses the planner before the episode starts) or ``None`` (not declared)."""

    returns_contingency_plan: ClassVar[bool | None] = None

    @abstractmethod
    def name(self) -> str:
        """Registry name of this planner configuration."""

    def reset(self) -> None:
        """Forget everything episode-specific (warm starts, last plan, episode-start queries)."""

    @abstractmethod
    def compute_plan(self, inp: PlannerInput) -> PlannerOutput:
        """Plan from ``inp``; must not raise on solver failure (return a fallback instead)."""

    def plan(self, inp: PlannerInput) -> PlannerOutput:
        """Time :meth:`compute_plan` and record the wall time (ms) in the diagnostics."""
        if not isinstance(inp, PlannerInput):
            raise ValueError(f"plan() expects a PlannerInput, got {type(inp).__name__}")
        t0 = time.perf_counter()
        out = self.compute_plan(inp)
        wall_ms = (time.perf_counter() - t0) * 1e3
        d = out.diagnostics
        if type(out) is PlannerOutput and type(d) is PlannerDiagnostics:  # replace() without its field walk
            return PlannerOutput(**{**out.__dict__, "diagnostics": PlannerDiagnostics(**{**d.__dict__,
                                                                                        "wall_ms": wall_ms})})
        return replace(out, diagnostics=replace(d, wall_ms=wall_ms))
