"""Sound over-approximation of the remaining TTL game from an exact frontier (used by :mod:`reach.bounds`).

Abstract state: a box ``[lo, hi]`` in the physical state with one corner ``r`` of the log-odds relative
to the analysed hypothesis ``h``, ``r_j = log b_j - log b_h`` (``j != h``). ``b_h`` decreases in every
``r_j``, so a real state ``(x, r')`` is *covered* by ``(box, r)`` when ``x`` lies in the box and
``r' <= r`` componentwise (``max``: the adversary-favourable corner) or ``r' >= r`` (``min``).

One abstract step, for every control ``u`` admissible at **some** point of the box (an upper bound of
``P(u | x; h)`` over the box at least ``delta``): the box's image under the dynamics (a hull, from the
system's :class:`BoxModel`), and ``r_j + max_x (log P(u|x;j) - log P(u|x;h))`` (``max``; ``min``: the
least, i.e. the fastest learning). By induction every real admissible sequence stays covered, so

* ``max``: a box is dropped only when its corner is in the target (then every covered real state is);
  the first level with no box left bounds the real TTL from above;
* ``min``: the first level at which some corner is in the target bounds the real TTL from below.

Boxes are merged by a partition of the physical space into cells (hull of the boxes whose centres share a
cell, componentwise max/min of ``r``); the cells double in size whenever more than ``max_boxes`` remain,
so each level costs at most ``max_boxes`` box evaluations. Rounding: every step widens boxes by
:data:`BOX_SLACK` and moves ``r`` by :data:`R_SLACK` towards the adversary's side.

A system offers the box model as ``JointSystem.box_model`` (see :class:`BoxModel`);
:func:`softmax_log_likelihood_box` bounds a Boltzmann likelihood whose Q is multilinear on grid cells.
"""
from __future__ import annotations

from typing import Optional, Protocol, Sequence

import numpy as np

from .learners import BayesLearner
from .query import AllControls, BeliefTarget, LikelyControls

BOX_SLACK = 1e-9  # widening of every box per step (physical units), covers rounding of the real dynamics
R_SLACK = 1e-9  # nats per step towards the adversary (max) / the learner (min)
_LOG_TINY = float(np.log(1e-300))  # the Bayes learner's floor on likelihoods (reach.learners._TINY)


class AbstractionUnavailable(ValueError):
    """The system, query or learner offers no sound box model (the bound path then proves nothing)."""


class BoxModel(Protocol):
    """Interval extension of a system's physical dynamics and likelihood.

    ``periods``: per physical coordinate, its period (e.g. ``2 pi`` for a heading) or ``None``;
    ``resolution``: per coordinate, a natural cell size (e.g. the likelihood grid's spacing).
    """

    periods: Sequence[Optional[float]]
    resolution: Sequence[float]

    def step_box(self, lo: np.ndarray, hi: np.ndarray, u: int) -> tuple[np.ndarray, np.ndarray]:
        """A box (N, d) containing ``f(x, u)`` for every ``x`` in ``[lo, hi]`` (rows)."""

    def log_likelihood_box(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds ``(N, U, K)`` of ``log P(u | x; theta_k)`` over each box."""


# ---- Boltzmann likelihoods with multilinear Q ----------------------------------------------------------
def _breakpoints(lo: np.ndarray, hi: np.ndarray, axis) -> tuple[np.ndarray, np.ndarray]:
    """Per box, the coordinates ``lo``, every grid line of ``axis`` strictly between, ``hi`` (bounded
    axes: clamped to the axis first). Returns (flat values, count per box)."""
    if not axis.periodic:
        lo, hi = np.clip(lo, axis.lo, axis.hi), np.clip(hi, axis.lo, axis.hi)
    sp = axis.spacing
    k0 = np.floor((lo - axis.lo) / sp).astype(np.int64) + 1
    k1 = np.ceil((hi - axis.lo) / sp).astype(np.int64) - 1
    m = np.maximum(k1 - k0 + 1, 0)
    point = hi <= lo
    cnt = np.where(point, 1, m + 2)
    off = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    owner = np.repeat(np.arange(lo.size), cnt)
    j = np.arange(int(cnt.sum())) - off[owner]
    vals = axis.lo + (k0[owner] + j - 1) * sp  # interior lines for 1 <= j <= m
    vals = np.where(j == 0, lo[owner], vals)
    vals = np.where((j == cnt[owner] - 1) & ~point[owner], hi[owner], vals)
    return vals, cnt


def box_vertices(axes, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points at which a function multilinear on every cell of ``axes`` attains its extremes over each box
    ``[lo_i, hi_i]``: the product of per-axis breakpoints (box ends and the grid lines between). Returns
    ``(points (P, d), offsets (N,))``: box ``i`` owns rows ``offsets[i]:offsets[i + 1]``."""
    n, d = lo.shape
    per = [_breakpoints(lo[:, a], hi[:, a], ax) for a, ax in enumerate(axes)]
    cnts = np.stack([c for _, c in per], axis=1)
    offs = [np.concatenate([[0], np.cumsum(c)[:-1]]) for _, c in per]
    tot = cnts.prod(axis=1)
    off = np.concatenate([[0], np.cumsum(tot)[:-1]])
    owner = np.repeat(np.arange(n), tot)
    local = np.arange(int(tot.sum())) - off[owner]
    pts = np.empty((owner.size, d))
    for a in range(d - 1, -1, -1):
        c = cnts[owner, a]
        pts[:, a] = per[a][0][offs[a][owner] + local % c]
        local = local // c
    return pts, off


def softmax_log_likelihood_box(q_at, axes, lo: np.ndarray, hi: np.ndarray, beta: float):
    """Bounds ``(N, U, K)`` of ``log P(u | x; k)`` over boxes for ``P ∝ exp(beta Q(x, u; k))`` where
    ``q_at(points) -> (P, U, K)`` is multilinear on the cells of ``axes`` (finite values).

    ``log P(u) = -log sum_v exp(beta (Q_v - Q_u))``; each difference ``Q_v - Q_u`` is itself multilinear
    on the cells (the same interpolation weights), so its range over a box is its range over
    :func:`box_vertices`; the bounds follow from monotonicity (exact for a box that is a point)."""
    pts, off = box_vertices(axes, lo, hi)
    q = np.asarray(q_at(pts), dtype=np.float64)  # (P, U, K)
    if not np.all(np.isfinite(q)):
        raise AbstractionUnavailable("the likelihood's Q has non-finite values (unavailable controls)")
    d = q[:, None, :, :] - q[:, :, None, :]  # (P, u, v, K): Q_v - Q_u
    dmin = np.minimum.reduceat(d, off, axis=0)
    dmax = np.maximum.reduceat(d, off, axis=0)
    b = float(beta)
    lp_lo = -_lse(b * dmax, axis=2)
    lp_hi = -_lse(b * dmin, axis=2)
    return lp_lo, lp_hi


def _lse(a: np.ndarray, axis: int) -> np.ndarray:
    m = np.max(a, axis=axis, keepdims=True)
    return (m + np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True))).squeeze(axis)


def interval_cos(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``[min, max]`` of ``cos`` over ``[a, b]`` (rad, ``a <= b``)."""
    lo = np.minimum(np.cos(a), np.cos(b))
    hi = np.maximum(np.cos(a), np.cos(b))
    two_pi = 2 * np.pi
    has_max = np.floor(b / two_pi) >= np.ceil(a / two_pi)  # a multiple of 2 pi inside
    has_min = np.floor((b - np.pi) / two_pi) >= np.ceil((a - np.pi) / two_pi)
    hi = np.where(has_max, 1.0, hi)
    lo = np.where(has_min, -1.0, lo)
    return lo, hi


# ---- the abstract game ---------------------------------------------------------------------------------
def _setup(system, query):
    box = getattr(system, "box_model", None)
    if box is None:
        raise AbstractionUnavailable("the system has no box_model")
    learner = system.learner
    if type(learner) is not BayesLearner or learner.coords != "logodds":
        raise AbstractionUnavailable("the bound path needs a log-odds BayesLearner")
    if not isinstance(query.target, BeliefTarget):
        raise AbstractionUnavailable("the bound path needs a BeliefTarget")
    ctrl = query.controls
    if isinstance(ctrl, LikelyControls):
        if ctrl.snap_axes is not None:
            raise AbstractionUnavailable("the bound path needs U^t at the exact state (no snap_axes)")
    elif not isinstance(ctrl, AllControls):
        raise AbstractionUnavailable("the bound path supports LikelyControls and AllControls")
    return box


def available(system, query) -> bool:
    """Whether the bound path applies to ``system`` and ``query`` (a box model, a log-odds Bayes learner,
    a BeliefTarget, LikelyControls at the exact state or AllControls)."""
    try:
        _setup(system, query)
    except AbstractionUnavailable:
        return False
    return True


def _to_r(e: np.ndarray, h: int) -> np.ndarray:
    """Log-odds coordinates ``e_j = log b_j / b_K`` (N, K-1) -> ``r_j = log b_j / b_h`` for ``j != h``."""
    full = np.concatenate([e, np.zeros((e.shape[0], 1))], axis=1)
    r = full - full[:, h : h + 1]
    return np.delete(r, h, axis=1)


def _to_e(r: np.ndarray, h: int) -> np.ndarray:
    """Inverse of :func:`_to_r`."""
    full = np.insert(r, h, 0.0, axis=1)  # log b_j / b_h for every j
    return full[:, :-1] - full[:, -1:]


class _Cells:
    """Merging of boxes by the cell of their centre (cell = ``scale * resolution``)."""

    def __init__(self, box, scale: float, r_cell: Optional[float] = None):
        self.res = np.asarray(box.resolution, dtype=np.float64)
        self.periods = list(box.periods)
        self.scale = self.scale0 = float(scale)
        self.r_cell = r_cell  # nats (at the initial scale): with two or more log-odds, boxes far apart in r stay apart

    def normalise(self, lo, hi):
        for a, p in enumerate(self.periods):
            if p is not None:
                s = np.floor(lo[:, a] / p) * p
                lo[:, a] -= s
                hi[:, a] -= s
        return lo, hi

    def merge(self, lo, hi, r, maximize: bool):
        cell = self.res * self.scale
        key = np.floor(0.5 * (lo + hi) / cell).astype(np.int64)
        if self.r_cell is not None and r.shape[1] > 1:
            key = np.concatenate([key, np.floor(r / (self.r_cell * self.scale / self.scale0)).astype(np.int64)], axis=1)
        key -= key.min(axis=0)
        span = key.max(axis=0) + 1
        flat = np.zeros(key.shape[0], dtype=np.int64)
        for a in range(key.shape[1]):
            flat = flat * int(span[a]) + key[:, a]
        order = np.argsort(flat, kind="stable")
        flat = flat[order]
        starts = np.flatnonzero(np.concatenate([[True], flat[1:] != flat[:-1]]))
        lo2 = np.minimum.reduceat(lo[order], starts, axis=0)
        hi2 = np.maximum.reduceat(hi[order], starts, axis=0)
        r2 = (np.maximum if maximize else np.minimum).reduceat(r[order], starts, axis=0)
        return lo2, hi2, r2


def abstract_ttl_steps(system, query, front: np.ndarray, k: int, steps: int, tol: float, max_boxes: int,
                       initial_scale: float = 0.05, r_cell: Optional[float] = None) -> tuple[int, int]:
    """Bound (steps) on the TTL from the exact frontier ``front`` (level ``k``, every row outside the
    target): ``max``: an upper bound (``-1``: the over-approximation does not reach the target within
    ``steps``); ``min``: a lower bound (``-1``: not within ``steps``). Returns ``(bound, largest number of
    boxes)``. Raises :class:`AbstractionUnavailable` where no sound box model applies."""
    box = _setup(system, query)
    maximize = query.strategy == "max"
    h = int(query.target.hypothesis)
    sd = system.state_dim
    ctrl = query.controls
    cells = _Cells(box, initial_scale, r_cell)
    lo, hi = cells.normalise(front[:, :sd].copy(), front[:, :sd].copy())
    r = _to_r(front[:, sd:], h)
    r = r + (R_SLACK if maximize else -R_SLACK) * (1.0 + np.abs(r))
    lo, hi, r = cells.merge(lo, hi, r, maximize)
    while lo.shape[0] > max_boxes:
        cells.scale *= 2
        lo, hi, r = cells.merge(lo, hi, r, maximize)
    boxes_max = lo.shape[0]
    log_delta = None
    if isinstance(ctrl, LikelyControls):
        log_delta = np.log(ctrl.delta) - 1e-9 if ctrl.delta > 0 else -np.inf
    for j in range(k, steps):
        lp_lo, lp_hi = box.log_likelihood_box(lo, hi)
        n_u = lp_lo.shape[1]
        if log_delta is None:
            allowed = np.ones((lo.shape[0], n_u), dtype=bool)
        else:
            allowed = lp_hi[:, :, h] >= log_delta
            # inclusive or not: ">= delta" over-approximates "> delta" (more options is sound)
            maybe_empty = np.all(lp_lo[:, :, h] < np.log(ctrl.delta) + 1e-9, axis=1) if ctrl.delta > 0 else \
                np.zeros(lo.shape[0], dtype=bool)
            if query.on_empty == "most-likely":
                best_lo = lp_lo[:, :, h].max(axis=1, keepdims=True)
                could_be_argmax = lp_hi[:, :, h] >= best_lo - 1e-9
                allowed |= maybe_empty[:, None] & could_be_argmax
        stuck = ~allowed.any(axis=1)
        if maximize and stuck.any():
            return -1, boxes_max  # covered states that cannot move stay outside the target forever
        fl_lo, fl_hi = np.maximum(lp_lo, _LOG_TINY), np.maximum(lp_hi, _LOG_TINY)  # the learner's floor
        if maximize:
            inc = np.delete(fl_hi, h, axis=2) - fl_lo[:, :, h : h + 1]  # (N, U, K-1)
        else:
            inc = np.delete(fl_lo, h, axis=2) - fl_hi[:, :, h : h + 1]
        los, his, rs = [], [], []
        for u in range(n_u):
            rows = np.flatnonzero(allowed[:, u])
            if rows.size == 0:
                continue
            a, b = box.step_box(lo[rows], hi[rows], u)
            los.append(a - BOX_SLACK)
            his.append(b + BOX_SLACK)
            rn = r[rows] + inc[rows, u, :]
            rs.append(rn + (R_SLACK if maximize else -R_SLACK) * (1.0 + np.abs(rn)))
        if not los:
            return (-1, boxes_max) if maximize else (-1, boxes_max)
        lo, hi, r = np.concatenate(los), np.concatenate(his), np.concatenate(rs)
        if not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)) or np.any(np.isnan(r)):
            raise AbstractionUnavailable("the box model returned non-finite boxes")
        z = np.concatenate([0.5 * (lo + hi), _to_e(np.where(np.isfinite(r), r, np.sign(r) * 1e300), h)], axis=1)
        inside = np.asarray(query.target(z, system), dtype=np.float64) <= tol
        if maximize:
            keep = ~inside
            lo, hi, r = lo[keep], hi[keep], r[keep]
            if lo.shape[0] == 0:
                return j + 1, boxes_max
        elif inside.any():
            return j + 1, boxes_max
        lo, hi = cells.normalise(lo, hi)
        lo, hi, r = cells.merge(lo, hi, r, maximize)
        while lo.shape[0] > max_boxes:
            cells.scale *= 2
            lo, hi, r = cells.merge(lo, hi, r, maximize)
        boxes_max = max(boxes_max, lo.shape[0])
    return -1, boxes_max


def allowed_in_boxes(lp_lo: np.ndarray, lp_hi: np.ndarray, h: int, delta: float) -> np.ndarray:
    """(N, U) controls admissible at SOME state of each box for ``U^t = {u : P(u | x; h) >= delta}``
    (``delta > 0``) from bounds ``lp_lo``/``lp_hi`` (N, U, K) of ``log P`` over the boxes: an upper bound
    reaches delta, or ``U^t`` may be empty in the box and ``u`` may be its most likely control (the empty-set
    rule's candidates: a superset of the real admissible sets whatever the rule)."""
    allowed = lp_hi[:, :, h] >= np.log(delta) - 1e-9
    maybe_empty = np.all(lp_lo[:, :, h] < np.log(delta) + 1e-9, axis=1)
    allowed |= maybe_empty[:, None] & (lp_hi[:, :, h] >= lp_lo[:, :, h].max(axis=1, keepdims=True) - 1e-9)
    return allowed


def worst_log_odds_after(system, query, front: np.ndarray, k: int, steps: int, max_boxes: int = 4096,
                         initial_scale: float = 0.05) -> np.ndarray:
    """Per other hypothesis ``j``, an upper bound of ``log b_j - log b_h`` (``h`` = the query's controls'
    hypothesis) over every joint state that admissible sequences reach at exactly level ``steps`` from the
    exact frontier ``front`` (level ``k``; rows are joint states). The target plays no part: the belief is
    followed past it. A negative bound for every ``j`` proves that ``h`` is the most likely hypothesis of
    every such state. Same abstraction as :func:`abstract_ttl_steps` (``max`` corners). Returns (K-1,)."""
    box = _setup(system, query)
    ctrl = query.controls
    h = int(ctrl.hypothesis) if isinstance(ctrl, LikelyControls) else int(query.target.hypothesis)
    sd = system.state_dim
    cells = _Cells(box, initial_scale, None)
    lo, hi = cells.normalise(front[:, :sd].copy(), front[:, :sd].copy())
    r = _to_r(front[:, sd:], h)
    r = r + R_SLACK * (1.0 + np.abs(r))
    lo, hi, r = cells.merge(lo, hi, r, True)
    while lo.shape[0] > max_boxes:
        cells.scale *= 2
        lo, hi, r = cells.merge(lo, hi, r, True)
    log_delta = np.log(ctrl.delta) - 1e-9 if isinstance(ctrl, LikelyControls) and ctrl.delta > 0 else None
    for _ in range(k, steps):
        lp_lo, lp_hi = box.log_likelihood_box(lo, hi)
        n_u = lp_lo.shape[1]
        if log_delta is None:
            allowed = np.ones((lo.shape[0], n_u), dtype=bool)
        else:
            allowed = allowed_in_boxes(lp_lo, lp_hi, h, ctrl.delta)
        fl_lo, fl_hi = np.maximum(lp_lo, _LOG_TINY), np.maximum(lp_hi, _LOG_TINY)
        inc = np.delete(fl_hi, h, axis=2) - fl_lo[:, :, h : h + 1]
        los, his, rs = [], [], []
        for u in range(n_u):
            rows = np.flatnonzero(allowed[:, u])
            if rows.size == 0:
                continue
            a, b = box.step_box(lo[rows], hi[rows], u)
            los.append(a - BOX_SLACK)
            his.append(b + BOX_SLACK)
            rn = r[rows] + inc[rows, u, :]
            rs.append(rn + R_SLACK * (1.0 + np.abs(rn)))
        if not los:
            break
        lo, hi, r = np.concatenate(los), np.concatenate(his), np.concatenate(rs)
        lo, hi = cells.normalise(lo, hi)
        lo, hi, r = cells.merge(lo, hi, r, True)
        while lo.shape[0] > max_boxes:
            cells.scale *= 2
            lo, hi, r = cells.merge(lo, hi, r, True)
    return r.max(axis=0)
