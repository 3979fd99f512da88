"""Predictions of the oncoming human car, one pose sequence per hypothesis.

A :class:`Predictor` maps the current human pose (3,) [x, y, heading] (highway-env frame) to
``{hypothesis: (steps + 1, 3) poses}`` at times ``0, dt, ..., steps * dt`` (row 0 = now).

- :class:`RouteFollowingPredictor`: constant speed along each hypothesis' lane centre line
  (from :mod:`contingency.road.geometry`) by pure pursuit, starting at the observed pose.
- :class:`BoltzmannDubinsPredictor`: the most likely action of ``reach``'s Boltzmann Dubins model
  ``P(u | x, g)`` rolled out with the model's exact Dubins step, per goal, then resampled to the
  planner's dt by linear interpolation in time (heading unwrapped first).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Protocol, Sequence

import numba
import numpy as np

from contingency.road.geometry import HYPOTHESES, IntersectionGeometry, Route, wrap_angle


class Predictor(Protocol):
    """Anything with ``predict(human_state (3,), steps, dt) -> {hypothesis: (steps+1, 3)}``."""

    def predict(self, human_state: np.ndarray, steps: int, dt: float) -> dict[str, np.ndarray]: ...


def _check_request(human_state: np.ndarray, steps: int, dt: float) -> np.ndarray:
    x = np.asarray(human_state, dtype=float)
    if x.shape != (3,) or not np.isfinite(x).all():
        raise ValueError(f"human_state must be a finite (3,) [x, y, heading], got {x.tolist()}")
    if not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be > 0 seconds, got {dt!r}")
    return x


class RouteFollowingPredictor:
    """Constant ``speed`` (m/s) along each hypothesis' route centre line, by pure pursuit.

    The predicted car is a Dubins car (x' = v cos psi, y' = v sin psi, psi' = omega) starting at the
    observed pose; at every step it steers towards the centre-line point ``lookahead`` metres beyond
    its projection on the route, ``omega = clip(2 v sin(alpha) / lookahead, +-max_turn_rate)``, alpha =
    bearing of that point relative to the heading. On the route it stays on the straights and within
    a few centimetres of the arcs (13 m radius); the turn rate is capped (default 1.5 x speed / 13 m,
    i.e. the ``highway`` Dubins human's rate plus room to correct); off the route (e.g. a car that has already passed the
    turn) it converges back with a physically possible turn instead of jumping. This is the model a
    lane-based predictor assumes, and what the rational Dubins human of ``reach`` does up to its
    turn-rate quantisation.
    """

    def __init__(self, speed: float = 6.0, geometry: IntersectionGeometry | None = None,
                 hypotheses: Sequence[str] = HYPOTHESES, lookahead: float = 4.0,
                 max_turn_rate: float | None = None, substeps: int = 1, resolution: float = 0.1,
                 routes: dict[str, Route] | None = None) -> None:
        geometry = geometry or IntersectionGeometry()
        if max_turn_rate is None:  # 1.5 x what the 13 m left-turn lane needs: the Dubins human's rate + room to correct
            max_turn_rate = 1.5 * max(speed, 0.1) / geometry.left_turn_radius
        if not (np.isfinite(speed) and 0.0 <= speed <= 40.0):
            raise ValueError(f"speed must be in [0, 40] m/s, got {speed!r}")
        if not (np.isfinite(lookahead) and lookahead > 0):
            raise ValueError(f"lookahead must be > 0 metres, got {lookahead!r}")
        if not (np.isfinite(max_turn_rate) and max_turn_rate > 0):
            raise ValueError(f"max_turn_rate must be > 0 rad/s, got {max_turn_rate!r}")
        if not (isinstance(substeps, int) and substeps >= 1):
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        if not (0 < resolution <= 1.0):
            raise ValueError(f"resolution must be in (0, 1] metres, got {resolution!r}")
        self.speed, self.lookahead, self.max_turn_rate = float(speed), float(lookahead), float(max_turn_rate)
        self.substeps = substeps
        routes = geometry.human_routes() if routes is None else routes  # e.g. geometry.human_routes_3way()
        missing = [h for h in hypotheses if h not in routes]
        if missing:
            raise ValueError(f"unknown hypotheses {missing}; valid: {list(routes)}")
        self.routes: dict[str, Route] = {h: routes[h] for h in hypotheses}
        # dense centre-line samples for a fast local nearest-point search
        self._res = float(resolution)
        self._pts = {h: r.pose_at(np.arange(0.0, r.length, resolution))[:, :2] for h, r in self.routes.items()}
        self._pts_x = {h: np.ascontiguousarray(p[:, 0]) for h, p in self._pts.items()}
        self._pts_y = {h: np.ascontiguousarray(p[:, 1]) for h, p in self._pts.items()}

    def predict(self, human_state: np.ndarray, steps: int, dt: float) -> dict[str, np.ndarray]:
        x0 = _check_request(human_state, steps, dt)
        out = {}
        h = dt / self.substeps
        ahead = int(round(self.lookahead / self._res))
        window = int(np.ceil(self.speed * h / self._res)) + 3
        v, wmax = self.speed, self.max_turn_rate
        px, py, psi = float(x0[0]), float(x0[1]), float(x0[2])
        for name, route in self.routes.items():
            xs, ys = self._pts_x[name], self._pts_y[name]
            i = min(max(round(route.frenet_s(px, py) / self._res), 0), len(xs) - 1)  # = frenet's s, clipped
            out[name] = _pursue(xs, ys, px, py, psi, i, int(steps), self.substeps,
                                h, ahead, window, v, wmax, self.lookahead)
        return out


@numba.njit(cache=True)
def _pursue(xs: np.ndarray, ys: np.ndarray, x: float, y: float, psi: float, i: int, steps: int, substeps: int,
            h: float, ahead: int, window: int, v: float, wmax: float, lookahead: float) -> np.ndarray:
    """Pure pursuit along the centre-line samples (xs, ys) from pose (x, y, psi) and sample i:
    (steps + 1, 3) poses every ``substeps`` frames of ``h`` s (the loop of
    :meth:`RouteFollowingPredictor.predict`, compiled; the same floating-point operations in the
    same order as the plain-Python loop it replaced, so the same numbers)."""
    n = len(xs)
    rows = np.empty((steps + 1, 3))
    rows[0, 0], rows[0, 1], rows[0, 2] = x, y, psi
    for k in range(steps):
        for _ in range(substeps):
            best = math.inf  # nearest centre-line sample in the window (first of equals)
            lo, hi = max(i - 3, 0), min(i + window, n)
            for q in range(lo, hi):
                dx, dy = xs[q] - x, ys[q] - y
                d = dx * dx + dy * dy
                if d < best:
                    best, i = d, q
            t = min(i + ahead, n - 1)
            alpha = math.atan2(ys[t] - y, xs[t] - x) - psi
            omega = min(max(2.0 * v * math.sin(alpha) / lookahead, -wmax), wmax)
            mid = psi + 0.5 * omega * h  # midpoint rule for the position update
            x, y, psi = x + v * math.cos(mid) * h, y + v * math.sin(mid) * h, psi + omega * h
        rows[k + 1, 0], rows[k + 1, 1], rows[k + 1, 2] = x, y, math.atan2(math.sin(psi), math.cos(psi))
    return rows


def resample_poses(poses: np.ndarray, src_dt: float, dt: float, steps: int) -> np.ndarray:
    """Poses (m+1, 3) sampled every ``src_dt`` -> (steps+1, 3) every ``dt`` by linear interpolation
    in time (heading unwrapped, then wrapped back); holds the last pose beyond the source's end."""
    poses = np.asarray(poses, dtype=float)
    t_src = src_dt * np.arange(len(poses))
    t = dt * np.arange(steps + 1)
    head = np.unwrap(poses[:, 2])
    return np.column_stack([np.interp(t, t_src, poses[:, 0]), np.interp(t, t_src, poses[:, 1]),
                            wrap_angle(np.interp(t, t_src, head))])


class BoltzmannDubinsPredictor:
    """Most-likely-action rollout of ``reach``'s intersection model, per goal.

    ``model`` needs ``.dt`` (s), ``.goal_names``, ``.step(x (N,3), u (N,) int) -> (N,3)`` and
    ``.likelihood(x (N,3)) -> (N, n_u, n_goals)`` (see docs/architecture.md, Interfaces). At each model step the
    action ``argmax_u P(u | x, g)`` is taken (ties -> lowest index), so the prediction is the
    Boltzmann-rational human's modal path under each goal, in the same dynamics ``reach`` analyses.
    """

    def __init__(self, model: Any, hypotheses: Sequence[str] = HYPOTHESES,
                 goal_index: Mapping[str, int] | None = None) -> None:
        for attr in ("dt", "step", "likelihood"):
            if not hasattr(model, attr):
                raise ValueError(f"model must provide .{attr} (see docs/architecture.md, Interfaces)")
        self.model = model
        names = list(getattr(model, "goal_names", hypotheses))
        if goal_index is None:
            missing = [h for h in hypotheses if h not in names]
            if missing:
                raise ValueError(f"model goals {names} lack hypotheses {missing}; pass goal_index")
            goal_index = {h: names.index(h) for h in hypotheses}
        self.goal_index = dict(goal_index)

    def predict(self, human_state: np.ndarray, steps: int, dt: float) -> dict[str, np.ndarray]:
        x0 = _check_request(human_state, steps, dt)
        mdt = float(self.model.dt)
        n = int(np.ceil(steps * dt / mdt - 1e-9))
        h_names = list(self.goal_index)
        gi = np.array([self.goal_index[h] for h in h_names])
        x = np.repeat(x0[None], len(h_names), axis=0)  # one rollout per goal, batched
        traj = [x.copy()]
        for _ in range(n):
            lik = np.asarray(self.model.likelihood(x))  # (G, n_u, n_goals)
            u = np.argmax(lik[np.arange(len(h_names)), :, gi], axis=1)
            x = np.asarray(self.model.step(x, u), dtype=float)
            traj.append(x.copy())
        traj = np.stack(traj, axis=1)  # (G, n+1, 3)
        return {h: resample_poses(traj[i], mdt, dt, steps) for i, h in enumerate(h_names)}
