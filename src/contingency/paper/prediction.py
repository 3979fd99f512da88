"""The paper scene's human predictions and TTL model (PAPER frame: x right, y up; m, s, rad).

The human's prediction per goal is the reference's spline planner path from its start to that goal
(corner blocks only, no interaction, :func:`contingency.paper.splines.single_spline_search`); the
paper's TTL model is ``reach``'s ``reference`` preset.
"""
from __future__ import annotations

import functools

import numpy as np
from reach.scenarios.intersection import ttl_oracle

from contingency.human.model import DEFAULT_CONFIDENCE, DEFAULT_THRESHOLD, load_human_model
from contingency.road.geometry import HYPOTHESES
from contingency.paper.scene import PAPER, from_highway_frame, to_highway_frame
from contingency.paper.splines import single_spline_search

__all__ = ["human_prediction", "human_predictions", "paper_model", "paper_ttl_s", "PaperPredictor",
           "HighwayFramePredictor"]


@functools.lru_cache(maxsize=64)
def _prediction(goal: str, human_speed: float, grid: int) -> np.ndarray:
    if goal not in HYPOTHESES:
        raise ValueError(f"goal must be one of {HYPOTHESES}, got {goal!r}")
    g = PAPER.goals[HYPOTHESES.index(goal)]
    start = np.array([*PAPER.human_start, human_speed])
    traj = single_spline_search(start, g, PAPER, grid=grid, robot=False, predictions=())
    if traj is None:
        raise ValueError(f"no feasible spline from the human start to goal {goal!r} at {human_speed} m/s")
    traj.setflags(write=False)
    return traj


def human_prediction(goal: str, human_speed: float, grid: int = 15) -> np.ndarray:
    """The reference's prediction of the human for ``goal``: the spline planner's path (50, 4)
    [x, y, heading, speed] at the scene's waypoint times, from the human start at ``human_speed``
    m/s to the goal (``grid`` x ``grid`` end points over the world, final heading = the goal's,
    final speed 0.01; corner blocks only, no interaction). Cached per process."""
    v = float(human_speed)
    if not (np.isfinite(v) and 0.0 <= v <= PAPER.v_max):
        raise ValueError(f"human_speed must be in [0, {PAPER.v_max}] m/s, got {human_speed!r}")
    return _prediction(goal, round(v, 9), int(grid))


def human_predictions(human_speed: float, grid: int = 15) -> dict[str, np.ndarray]:
    """Both goals' predictions (see :func:`human_prediction`)."""
    return {g: human_prediction(g, human_speed, grid) for g in HYPOTHESES}


def _resample(path: np.ndarray, steps: int, dt: float) -> np.ndarray:
    """Poses (steps+1, 3) at times k*dt from a path at the scene's waypoint times (held at the end)."""
    t = dt * np.arange(steps + 1)
    if steps == PAPER.waypoints - 1 and abs(dt - PAPER.dt) < 1e-9:
        return np.array(path[:, :3])
    h = np.unwrap(path[:, 2])
    return np.stack([np.interp(t, PAPER.times, path[:, 0]), np.interp(t, PAPER.times, path[:, 1]),
                     np.interp(t, PAPER.times, h)], axis=-1)


class PaperPredictor:
    """The scene's predictor in the paper frame: ``predict(x_h, steps, dt)`` -> {goal: (steps+1, 3)}
    = the reference prediction paths at ``human_speed`` (the observed pose must be the human start:
    the protocol plans once, at t = 0)."""

    def __init__(self, human_speed: float, grid: int = 15) -> None:
        self.paths = human_predictions(human_speed, grid)

    def predict(self, human_state: np.ndarray, steps: int, dt: float) -> dict[str, np.ndarray]:
        x = np.asarray(human_state, float)
        if np.hypot(*(x[:2] - np.asarray(PAPER.human_start[:2]))) > 1e-6:
            raise ValueError("PaperPredictor predicts from the human start only (plan-once protocol)")
        return {g: _resample(p, steps, dt) for g, p in self.paths.items()}


class HighwayFramePredictor:
    """A paper-frame predictor seen from highway-env's frame (for planners that plan there)."""

    def __init__(self, inner: PaperPredictor) -> None:
        self.inner = inner

    def predict(self, human_state: np.ndarray, steps: int, dt: float) -> dict[str, np.ndarray]:
        x = from_highway_frame(np.asarray(human_state, float)[None])[0]
        out = self.inner.predict(x, steps, dt)
        res = {}
        for g, p in out.items():
            q = to_highway_frame(p)
            q[:, 2] = np.unwrap(q[:, 2])
            res[g] = q
        return res


_MODELS: dict = {}


def paper_model():
    """``reach``'s ``reference`` intersection model (paper frame), built once per process."""
    return load_human_model(None, preset="reference")


def paper_ttl_s(prior: float, threshold: float = DEFAULT_THRESHOLD, confidence: float = DEFAULT_CONFIDENCE,
                exact: bool = False) -> dict[str, float]:
    """Worst-case TTL (s) per goal at the human start for prior b(g1) = ``prior``, from ``reach``'s
    ``reference`` preset (``ttl_oracle``); keys "g1", "g2" and "max" (the max-TTL branch time:
    1.3362 s at threshold 0.27 for every prior of Table I).

    This is the paper's own computation, the reference grid (``exact=False``): Table I's protocol. The
    exact worst case of the same model (``reach ttl intersection --preset reference --exact``) is one
    step longer for priors 0.5 and 0.8 (1.4253 s): the paper's grid was one step optimistic there.
    ``exact=True`` answers with that exact worst case (the ``max-ttl-exact`` rows)."""
    key = ("oracle", float(threshold), float(confidence), bool(exact))
    if key not in _MODELS:
        _MODELS[key] = ttl_oracle(paper_model(), threshold=threshold, confidence=confidence, exact=bool(exact))
    o = _MODELS[key]
    ttl = o.ttl_s(np.asarray(PAPER.human_start), np.array([prior, 1.0 - prior]))
    return {**ttl, "max": max(ttl.values())}
