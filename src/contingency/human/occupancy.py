"""Set predictions of the oncoming human: where EVERY likely human of each hypothesis can be, as capsules.

The humans covered are the ones the branch-time guarantee covers: a Dubins car at the model's speed whose
every turn-rate choice lies in ``U^t = {u : P(u | x; g) >= delta}`` at its exact state (``delta`` the
episode's ``threshold``), and that keeps its lane (zero turn rate) once inside its goal's region (what the
simulated humans do). :func:`reach.forward_occupancy` gives, per model step, boxes of (x, y, heading)
that contain every such state; :class:`OccupancyPredictor` turns them into what the planner's collision
rows take: per planner step ``k`` and hypothesis, ``M`` capsules, each the human's own covering capsule
(:class:`~contingency.road.footprints.CapsuleFootprint`) at a representative pose, grown by an inflation
``rho``.

Why it is sound: a point of the human's capsule at pose (c, psi) in a box is ``c + s d(psi) + v`` with
``|s| <= a`` (the half segment) and ``|v| <= r_c``; its distance to the point ``c' + s d(psi')`` of the
representative's segment is at most ``|c - c'| + a |d(psi) - d(psi')| + r_c = |c - c'| + 2 a
sin(|psi - psi'| / 2) + r_c``. So with ``rho`` the largest ``|c - c'| + 2 a sin(|psi - psi'| / 2)`` over the
boxes' corners (the heading difference at its largest over each box's interval), the representative's
capsule with radius ``r_c + rho`` contains every human footprint of the cluster. Planner step ``k``
covers model steps ``r k - r/2 .. r k + r/2`` (``r`` = planner dt / model dt): the human anywhere within
half a planner step of the sample, at the model's steps. Frame: highway-env's intersection frame; m, rad.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numba
import numpy as np

from reach.occupancy import ControlInDisc, forward_occupancy

from contingency.road.footprints import CapsuleFootprint, footprint
from contingency.road.geometry import HYPOTHESES, wrap_angle

__all__ = ["SetPrediction", "OccupancyPredictor", "capsule_cover", "boxes_clearance"]

_COVERS: dict = {}  # process cache: (model id, state, goal, delta, budgets) -> (model, reach.Occupancy)
_COVERS_SIZE = 16


@dataclass(frozen=True)
class SetPrediction:
    """One hypothesis' cover over the planner's steps: ``poses`` (M, steps + 1, 3) representative capsule
    poses, ``inflation`` (M, steps + 1) m (the capsule's radius grows by it)."""

    poses: np.ndarray
    inflation: np.ndarray


@numba.njit(cache=True)
def _wrap(a: float) -> float:
    """``a`` (rad) wrapped into ``[-pi, pi)``."""
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


@numba.njit(cache=True)
def _cover_group(lo: np.ndarray, hi: np.ndarray, half_segment: float) -> tuple:
    """(x, y, heading, rho) of one capsule covering every footprint posed in the boxes ``lo``/``hi`` (n, 3):
    the middle of their x, y hull and of the shortest heading arc found (references: the circular mean of the
    boxes' middle headings and up to 8 of those headings; any reference gives a valid arc, each interval
    unwrapped next to it), rho the bound of the module docstring."""
    n = lo.shape[0]
    x0, y0, x1, y1 = np.inf, np.inf, -np.inf, -np.inf
    full = False
    sx, sy = 0.0, 0.0
    mids = np.empty(n)
    for i in range(n):
        x0, y0 = min(x0, lo[i, 0]), min(y0, lo[i, 1])
        x1, y1 = max(x1, hi[i, 0]), max(y1, hi[i, 1])
        full = full or hi[i, 2] - lo[i, 2] >= 2 * math.pi
        mids[i] = _wrap(0.5 * (lo[i, 2] + hi[i, 2]))
        sx += math.cos(mids[i])
        sy += math.sin(mids[i])
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    psi, best = 0.0, np.inf
    if not full:
        srt = np.sort(mids)
        m = min(8, n)
        for c in range(m + 1):
            ref = math.atan2(sy, sx) if c == 0 else srt[(c - 1) * (n - 1) // max(m - 1, 1)]
            a, b = np.inf, -np.inf
            for i in range(n):
                d = _wrap(lo[i, 2] - ref)
                a = min(a, d)
                b = max(b, d + (hi[i, 2] - lo[i, 2]))
            if b - a < best:
                best, psi = b - a, _wrap(ref + 0.5 * (a + b))
    rho = 0.0
    for i in range(n):
        dx = max(abs(lo[i, 0] - cx), abs(hi[i, 0] - cx))
        dy = max(abs(lo[i, 1] - cy), abs(hi[i, 1] - cy))
        if full:
            gap = math.pi
        else:
            d_lo = _wrap(lo[i, 2] - psi)
            d_hi = d_lo + (hi[i, 2] - lo[i, 2])
            gap = math.pi if (d_hi >= math.pi or hi[i, 2] - lo[i, 2] >= 2 * math.pi) else max(abs(d_lo), abs(d_hi))
        rho = max(rho, math.hypot(dx, dy) + 2.0 * half_segment * math.sin(0.5 * gap))
    return cx, cy, psi, rho + 1e-9


@numba.njit(cache=True)
def _principal_order(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Boxes (rows of ``lo``/``hi``) ordered (stably) along the principal axis of their x, y centres: the
    top eigenvector of the centres' scatter matrix, signed so that its first non-zero entry is positive."""
    n = lo.shape[0]
    cx = np.empty(n)
    cy = np.empty(n)
    for i in range(n):
        cx[i] = 0.5 * (lo[i, 0] + hi[i, 0])
        cy[i] = 0.5 * (lo[i, 1] + hi[i, 1])
    cx -= cx.mean()
    cy -= cy.mean()
    a, b, d = np.sum(cx * cx), np.sum(cx * cy), np.sum(cy * cy)
    if b == 0.0:
        vx, vy = (1.0, 0.0) if a >= d else (0.0, 1.0)
    else:
        lam = 0.5 * (a + d) + math.sqrt((0.5 * (a - d)) ** 2 + b * b)
        vx, vy = (lam - d, b) if a >= d else (b, lam - a)
        if vx < 0.0 or (vx == 0.0 and vy < 0.0):
            vx, vy = -vx, -vy
    return np.argsort(cx * vx + cy * vy, kind="mergesort")


@numba.njit(cache=True)
def _cover_into(lo: np.ndarray, hi: np.ndarray, m: int, half_segment: float, poses: np.ndarray, rho: np.ndarray) -> None:
    """``m`` capsules covering every footprint posed in the boxes ``lo``/``hi`` (n, 3) into ``poses`` (m, 3)
    and ``rho`` (m,) (see :func:`capsule_cover`)."""
    n = lo.shape[0]
    groups = min(m, n)
    order = _principal_order(lo, hi) if (n > 1 and m > 1) else np.arange(n)
    start = 0
    for g in range(groups):  # np.array_split's sizes: the first n % groups parts one longer
        size = n // groups + (1 if g < n % groups else 0)
        idx = order[start:start + size]
        start += size
        cx, cy, psi, r = _cover_group(lo[idx], hi[idx], half_segment)
        poses[g, 0], poses[g, 1], poses[g, 2] = cx, cy, psi
        rho[g] = r
    for g in range(groups, m):  # fewer boxes than capsules: the last capsule repeated
        poses[g] = poses[groups - 1]
        rho[g] = rho[groups - 1]


@numba.njit(cache=True)
def _covers_per_step(lo: np.ndarray, hi: np.ndarray, offsets: np.ndarray, ratio: int, steps: int, m: int,
                     half_segment: float, poses: np.ndarray, rho: np.ndarray) -> None:
    """Planner step ``k = 0..steps``: the capsules of the model levels ``ratio k - ratio // 2 .. ratio k +
    ratio // 2`` (boxes of level ``j``: rows ``offsets[j]:offsets[j + 1]``) into ``poses[:, k]``, ``rho[:, k]``."""
    levels = offsets.shape[0] - 1
    half = ratio // 2
    for k in range(steps + 1):
        j0 = max(0, ratio * k - half)
        j1 = min(levels - 1, ratio * k + half)
        a, b = offsets[j0], offsets[j1 + 1]
        _cover_into(lo[a:b], hi[a:b], m, half_segment, poses[:, k], rho[:, k])


def capsule_cover(boxes: np.ndarray, m: int, half_segment: float = CapsuleFootprint().half_segment
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``m`` capsules covering every footprint posed in ``boxes`` (n, 2, 3) [lo/hi of x, y, heading]: the
    boxes are split into ``m`` groups along the principal axis of their centres (fewer if fewer boxes;
    the last group repeated), each group's representative pose is the middle of its x, y hull and of its
    shortest heading arc, its inflation the bound of the module docstring. Returns (poses (m, 3), rho (m,))."""
    b = np.asarray(boxes, dtype=float)
    if b.ndim != 3 or b.shape[1:] != (2, 3) or b.shape[0] == 0:
        raise ValueError(f"boxes must have shape (n >= 1, 2, 3), got {b.shape}")
    if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1:
        raise ValueError(f"m must be an integer >= 1, got {m!r}")
    poses, rho = np.empty((int(m), 3)), np.empty(int(m))
    _cover_into(np.ascontiguousarray(b[:, 0]), np.ascontiguousarray(b[:, 1]), int(m), float(half_segment), poses, rho)
    return poses, rho


def _rect_segment_distance(rect: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Distance (m) between a convex polygon ``rect`` (4, 2) and segments p_i q_i (n, 2); 0 where they meet."""
    a = rect
    b = np.roll(rect, -1, axis=0)

    def pt_seg(x, s0, s1):  # distance of points x (n, 2) to segments s0 s1 (n or 1, 2)
        d = s1 - s0
        t = np.clip(np.sum((x - s0) * d, axis=-1) / np.maximum(np.sum(d * d, axis=-1), 1e-300), 0.0, 1.0)
        return np.hypot(*(x - s0 - t[..., None] * d).T)

    best = np.full(p.shape[0], np.inf)
    for i in range(4):  # segment ends to the polygon's edges, the polygon's corners to the segment
        best = np.minimum(best, pt_seg(p, a[i][None], b[i][None]))
        best = np.minimum(best, pt_seg(q, a[i][None], b[i][None]))
        best = np.minimum(best, pt_seg(np.broadcast_to(a[i], p.shape), p, q))
    # the segment crosses the polygon: an end inside, or it crosses an edge
    def cross(o, u, v):
        return (u[..., 0] - o[..., 0]) * (v[..., 1] - o[..., 1]) - (u[..., 1] - o[..., 1]) * (v[..., 0] - o[..., 0])
    inside = np.ones(p.shape[0], dtype=bool)
    for i in range(4):
        inside &= cross(a[i][None], b[i][None], p) >= 0
    inside2 = np.ones(p.shape[0], dtype=bool)
    for i in range(4):
        inside2 &= cross(a[i][None], b[i][None], p) <= 0
    hit = inside | inside2
    for i in range(4):
        d1, d2 = cross(a[i][None], b[i][None], p), cross(a[i][None], b[i][None], q)
        d3, d4 = cross(p, q, np.broadcast_to(a[i], p.shape)), cross(p, q, np.broadcast_to(b[i], p.shape))
        hit |= (d1 * d2 <= 0) & (d3 * d4 <= 0)
    return np.where(hit, 0.0, best)


def boxes_clearance(robot_pose: np.ndarray, boxes: np.ndarray, cap: CapsuleFootprint = CapsuleFootprint()) -> float:
    """A sound lower bound (m) on the signed distance between the robot's footprint at ``robot_pose``
    (x, y, heading) and the human's footprint at ANY pose in ``boxes`` (n, 2, 3): per box, the distance from
    the robot's rectangle to the segment of the human's capsule at the box's centre pose, minus the capsule's
    radius and the box's inflation (:func:`capsule_cover` with one capsule per box). >= 0 certifies that
    no such pose overlaps the robot; a negative value is not a penetration depth, only "not certified"."""
    b = np.asarray(boxes, dtype=float)
    if b.shape[0] == 0:
        return math.inf
    rect = footprint(*np.asarray(robot_pose, dtype=float)[:3])
    cx = 0.5 * (b[:, 0, 0] + b[:, 1, 0])
    cy = 0.5 * (b[:, 0, 1] + b[:, 1, 1])
    psi = wrap_angle(0.5 * (b[:, 0, 2] + b[:, 1, 2]))
    half = 0.5 * (b[:, 1, 2] - b[:, 0, 2])
    rho = np.hypot(0.5 * (b[:, 1, 0] - b[:, 0, 0]), 0.5 * (b[:, 1, 1] - b[:, 0, 1])) \
        + 2.0 * cap.half_segment * np.sin(0.5 * np.minimum(half, np.pi))
    u = np.column_stack([np.cos(psi), np.sin(psi)])
    p = np.column_stack([cx, cy]) - cap.half_segment * u
    q = np.column_stack([cx, cy]) + cap.half_segment * u
    d = _rect_segment_distance(rect, p, q) - cap.radius - rho
    return float(d.min())


class OccupancyPredictor:
    """Set predictions from ``reach``'s intersection model (see the module docstring).

    ``model``: a ``reach`` IntersectionModel (``system``, ``query``, ``dt``, ``human``); ``threshold``:
    delta of ``U^t``; ``capsules``: M per hypothesis and step; ``max_nodes`` / ``max_boxes``: the
    occupancy's exact frontier and box budget (:func:`reach.forward_occupancy`). ``predict`` gives one
    representative pose per step (the first capsule's), for what needs a single path (initial guesses,
    pictures); ``predict_sets`` the covers; ``occupancy`` the raw covers per model step."""

    def __init__(self, model: Any, hypotheses: Sequence[str] = HYPOTHESES, threshold: float = 0.27,
                 confidence: float = 0.9, capsules: int = 1, max_nodes: int = 1024, max_boxes: int = 256,
                 goal_index: Mapping[str, int] | None = None) -> None:
        for attr in ("system", "query", "dt", "human"):
            if not hasattr(model, attr):
                raise ValueError(f"set predictions need a reach intersection model (it lacks .{attr})")
        if not (isinstance(capsules, int) and 1 <= capsules <= 8):
            raise ValueError(f"capsules must be an integer in [1, 8], got {capsules!r}")
        if not (isinstance(threshold, (int, float)) and 0.0 <= float(threshold) <= 1.0):
            raise ValueError(f"threshold must be in [0, 1], got {threshold!r}")
        names = list(model.goal_names)
        self.goal_index = dict(goal_index) if goal_index is not None else {h: names.index(h) for h in hypotheses
                                                                           if h in names}
        missing = [h for h in hypotheses if h not in self.goal_index]
        if missing:
            raise ValueError(f"model goals {names} lack hypotheses {missing}")
        self.model, self.hypotheses = model, tuple(hypotheses)
        self.threshold, self.confidence, self.capsules = float(threshold), float(confidence), capsules
        self.max_nodes, self.max_boxes = int(max_nodes), int(max_boxes)
        rates = np.asarray(model.turn_rates, dtype=float)
        self.keep_lane = int(np.argmin(np.abs(rates)))
        axes = model.human.axes
        self._goal_pad = 0.5 * math.hypot(axes[0].spacing, axes[1].spacing)  # nearest-node goal test
        self._sets: tuple | None = None  # (request key, covers) of the last predict_sets call
        self.last_ms: float = 0.0  # wall time of the last occupancy computation (ms)

    def _extra(self, g: int) -> ControlInDisc:
        """Keep-lane wherever the human may be in goal ``g``'s region (what the simulated humans do)."""
        goal = self.model.config.goals[g]
        return ControlInDisc(float(goal.x), float(goal.y), float(goal.radius + self._goal_pad), self.keep_lane,
                             len(self.model.turn_rates))

    def occupancy(self, human_state: np.ndarray, model_steps: int) -> dict:
        """``{hypothesis: reach.Occupancy}`` over ``model_steps`` model steps from ``human_state`` (3,); the
        covers of recent states are shared by every predictor of the same model and settings in the
        process (a longer cover answers a shorter request)."""
        x0 = np.asarray(human_state, dtype=float).reshape(3)
        out = {}
        t0 = time.perf_counter()
        for h in self.hypotheses:
            g = self.goal_index[h]
            key = (id(self.model), x0.tobytes(), g, self.threshold, self.max_nodes, self.max_boxes)
            hit = _COVERS.get(key)
            if hit is None or hit[0] is not self.model or hit[1].steps < int(model_steps):
                q = self.model.query(g, "max", self.threshold, self.confidence)
                occ = forward_occupancy(self.model.system, q, x0, int(model_steps), max_nodes=self.max_nodes,
                                        max_boxes=self.max_boxes, extra=self._extra(g))
                while len(_COVERS) >= _COVERS_SIZE:
                    _COVERS.pop(next(iter(_COVERS)))
                _COVERS[key] = hit = (self.model, occ)
            out[h] = hit[1]
        self.last_ms = (time.perf_counter() - t0) * 1e3
        return out

    def ratio(self, dt: float) -> int:
        r = float(dt) / float(self.model.dt)
        if abs(r - round(r)) > 1e-9 or round(r) < 1:
            raise ValueError(f"set predictions need a planner dt that is a multiple of the model's "
                             f"{self.model.dt:g} s, got {dt:g} s")
        return int(round(r))

    def predict_sets(self, human_state: np.ndarray, steps: int, dt: float) -> dict[str, SetPrediction]:
        """Per hypothesis, the capsules of every planner step ``k = 0..steps`` of ``dt`` s (module docstring)."""
        key = (np.asarray(human_state, dtype=float).tobytes(), int(steps), float(dt))
        if self._sets is not None and self._sets[0] == key:
            return self._sets[1]
        r = self.ratio(dt)
        occ = self.occupancy(human_state, r * int(steps) + r // 2)
        out = {}
        half = CapsuleFootprint().half_segment
        for h, o in occ.items():
            poses = np.empty((self.capsules, steps + 1, 3))
            infl = np.empty((self.capsules, steps + 1))
            lo = np.ascontiguousarray(np.concatenate([b[:, 0] for b in o.boxes]))
            hi = np.ascontiguousarray(np.concatenate([b[:, 1] for b in o.boxes]))
            offsets = np.concatenate([[0], np.cumsum([b.shape[0] for b in o.boxes])]).astype(np.int64)
            _covers_per_step(lo, hi, offsets, r, int(steps), self.capsules, float(half), poses, infl)
            out[h] = SetPrediction(poses, infl)
        self._sets = (key, out)
        return out

    def predict(self, human_state: np.ndarray, steps: int, dt: float) -> dict[str, np.ndarray]:
        x0 = np.asarray(human_state, dtype=float).reshape(3)
        sets = self.predict_sets(x0, steps, dt)
        out = {}
        for h, s in sets.items():
            p = s.poses[0].copy()
            p[0] = x0
            out[h] = p
        return out
