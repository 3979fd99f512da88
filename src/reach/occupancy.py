"""Occupancy of the likely human: a sound cover, per step, of every physical state it can reach.

:func:`forward_occupancy` answers "where can the human be ``k`` steps from now?" for the humans a TTL
query certifies: every control of the sequence lies in the query's admissible set ``U^t(x)`` at the exact
state (:meth:`reach.Query.admissible`, e.g. ``{u : P(u | x; g) >= delta}``). The belief does not enter:
``U^t`` depends on the physical state and the analysed hypothesis only.

* **Exact phase.** The frontier of reachable states is enumerated with the exact dynamics, bit-equal
  states merged, while it holds at most ``max_nodes`` states (and the time budget lasts). Its boxes are
  points (``lo == hi``).
* **Box phase.** Then the frontier becomes boxes (merged by cells of the box model's resolution, coarser
  cells while more than ``max_boxes`` remain) propagated by the same interval abstraction that
  :func:`reach.ttl_bounds` uses (:mod:`reach.abstraction`): a box takes every control whose upper bound of
  ``P(u | x; g)`` over the box reaches ``delta`` (and, where ``U^t`` might be empty in the box, every control
  that might be the most likely), its image is a hull of the exact step over the box, widened by
  :data:`reach.abstraction.BOX_SLACK`. By induction every real admissible sequence stays inside some box.

Cost: at most ``max_nodes`` states per exact level, at most ``max_boxes`` boxes per box level; the time
budget ends the exact phase (never the cover), so the cover is always complete.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from .abstraction import BOX_SLACK, AbstractionUnavailable, _Cells, allowed_in_boxes
from .query import AllControls, LikelyControls, Query
from .system import JointSystem

__all__ = ["Occupancy", "ControlInDisc", "forward_occupancy", "DEFAULT_OCCUPANCY_NODES", "DEFAULT_OCCUPANCY_BOXES"]

DEFAULT_OCCUPANCY_NODES = 4096
"""Largest exact frontier (states) before the box phase takes over."""
DEFAULT_OCCUPANCY_BOXES = 256
"""Largest number of boxes per step of the box phase."""
TABLE_VERTICES = 512
"""Boxes over more grid-vertex combinations than this use the box model's per-cell table (``allowed_box``)."""
COMPILED_TABLE_VERTICES = 16
"""The compiled occupancy's bound over the box itself up to this many grid-vertex combinations, its table beyond."""
COMPILED_TABLE_SUB = 2
"""Parts per axis of each Q-grid cell in the compiled occupancy's table (2: half cells)."""


@dataclass(frozen=True)
class ControlInDisc:
    """``extra`` rule of :func:`forward_occupancy`: control ``control`` (index) is also allowed wherever the
    state (or some state of a box) lies within ``radius`` of ``(x, y)`` (the first two coordinates, the
    system's units), e.g. "keep the lane once in the goal's region". Callable as any ``extra``; systems
    with a compiled occupancy (:class:`reach.scenarios.dubins.DubinsBoxModel`) take it as data."""

    x: float
    y: float
    radius: float
    control: int
    n_controls: int

    def __post_init__(self) -> None:
        for name in ("x", "y", "radius"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
                raise ValueError(f"ControlInDisc.{name} must be a finite number, got {v!r}")
        if self.radius < 0:
            raise ValueError(f"ControlInDisc.radius must be >= 0, got {self.radius!r}")
        if isinstance(self.n_controls, bool) or not isinstance(self.n_controls, (int, np.integer)) or self.n_controls < 1:
            raise ValueError(f"ControlInDisc.n_controls must be an integer >= 1, got {self.n_controls!r}")
        if isinstance(self.control, bool) or not isinstance(self.control, (int, np.integer)) \
                or not 0 <= self.control < self.n_controls:
            raise ValueError(f"ControlInDisc.control must be an integer in [0, {self.n_controls - 1}], got {self.control!r}")

    def __call__(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        dx = np.maximum(np.maximum(lo[:, 0] - self.x, self.x - hi[:, 0]), 0.0)
        dy = np.maximum(np.maximum(lo[:, 1] - self.y, self.y - hi[:, 1]), 0.0)
        m = np.zeros((lo.shape[0], self.n_controls), dtype=bool)
        m[:, self.control] = np.hypot(dx, dy) <= self.radius
        return m


@dataclass(frozen=True)
class Occupancy:
    """Per step ``k = 0..steps``, ``boxes[k]`` (n_k, 2, d): lower / upper corners of boxes of physical states
    whose union contains every state an admissible sequence reaches in ``k`` steps. Periodic coordinates
    (``periods[a]`` not None) are unwrapped within a box (``lo <= hi``, ``lo`` in ``[0, period)``).
    ``exact``: every step's cover is the exact reachable point set; ``exact_steps``: the leading steps that
    are. ``dt``: seconds per step."""

    boxes: tuple
    exact: bool
    exact_steps: int
    dt: float
    periods: tuple

    @property
    def steps(self) -> int:
        return len(self.boxes) - 1

    def contains(self, x: np.ndarray, k: int, atol: float = 1e-9) -> np.ndarray:
        """Whether each state of ``x`` (N, d) lies in the cover of step ``k`` (within ``atol``)."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        b = self.boxes[int(k)]
        lo, hi = b[None, :, 0, :], b[None, :, 1, :]
        xx = np.repeat(x[:, None, :], b.shape[0], axis=1)
        for a, p in enumerate(self.periods):
            if p is not None:  # the representative of x's angle at or above the box's lower corner
                xx[..., a] = lo[..., a] + np.mod(xx[..., a] - lo[..., a] + atol, p) - atol
        inside = np.all((xx >= lo - atol) & (xx <= hi + atol), axis=2)
        return inside.any(axis=1)

    def area(self, k: int, axes: tuple = (0, 1), cell: float = 0.05) -> float:
        """Area (units of ``axes``) of the union of step ``k``'s boxes projected on two axes, counted on a
        raster of ``cell`` (0 for an exact point set)."""
        b = self.boxes[int(k)][:, :, list(axes)]
        if self.exact or b.shape[0] == 0:
            return 0.0
        lo, hi = b[:, 0].min(axis=0), b[:, 1].max(axis=0)
        n = np.maximum(np.ceil((hi - lo) / cell).astype(int), 1)
        if int(n[0]) * int(n[1]) > 4_000_000:
            raise ValueError(f"area raster of {n.tolist()} cells too fine; raise cell")
        gx = lo[0] + (np.arange(n[0]) + 0.5) * cell
        gy = lo[1] + (np.arange(n[1]) + 0.5) * cell
        hit = np.zeros((n[0], n[1]), dtype=bool)
        for (x0, y0), (x1, y1) in zip(b[:, 0], b[:, 1]):
            hit[np.ix_((gx >= x0) & (gx <= x1), (gy >= y0) & (gy <= y1))] = True
        return float(hit.sum()) * cell * cell

    def to_dict(self) -> dict:
        return {"exact": self.exact, "exact_steps": self.exact_steps, "dt_s": self.dt, "steps": self.steps,
                "boxes": [b.tolist() for b in self.boxes]}


def _check(system, query, z0, steps, max_nodes, time_budget_s, max_boxes):
    if not isinstance(system, JointSystem):
        raise ValueError(f"system must be a reach.JointSystem, got {type(system).__name__}")
    if not isinstance(query, Query):
        raise ValueError(f"query must be a reach.Query, got {type(query).__name__}")
    for name, v, least in (("steps", steps, 1), ("max_nodes", max_nodes, 1), ("max_boxes", max_boxes, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer, float)) or not math.isfinite(v) \
                or int(v) != v or v < least:
            raise ValueError(f"{name} must be an integer >= {least}, got {v!r}")
    if time_budget_s is not None and (isinstance(time_budget_s, bool) or not isinstance(time_budget_s, (int, float))
                                      or not (math.isfinite(time_budget_s) and time_budget_s > 0)):
        raise ValueError(f"time_budget_s must be a positive number of seconds or None, got {time_budget_s!r}")
    sd = system.state_dim
    z = np.asarray(z0, dtype=np.float64).reshape(-1)
    if z.shape[0] not in (sd, sd + system.estimate_dim):
        raise ValueError(f"z0 must be a physical state ({sd}) or a joint state ({sd + system.estimate_dim}), "
                         f"got {np.shape(z0)}")
    if not np.all(np.isfinite(z)):
        raise ValueError("z0 contains NaN or infinite entries")
    if not isinstance(query.controls, (LikelyControls, AllControls)):
        raise ValueError("forward_occupancy supports LikelyControls and AllControls")
    if isinstance(query.controls, LikelyControls) and query.controls.snap_axes is not None:
        raise ValueError("forward_occupancy needs U^t at the exact state (LikelyControls without snap_axes)")
    return z[:sd].copy()


def _unique(rows: np.ndarray) -> np.ndarray:
    if rows.shape[0] <= 1:
        return rows
    order = np.lexsort(rows.T[::-1])
    s = rows[order]
    keep = np.ones(s.shape[0], dtype=bool)
    keep[1:] = np.any(s[1:] != s[:-1], axis=1)
    return s[keep]


def forward_occupancy(system: JointSystem, query: Query, z0: np.ndarray, steps: int, *,
                      max_nodes: int = DEFAULT_OCCUPANCY_NODES, time_budget_s: Optional[float] = None,
                      max_boxes: int = DEFAULT_OCCUPANCY_BOXES,
                      extra: Optional[Callable[[np.ndarray, np.ndarray], np.ndarray]] = None,
                      initial_scale: float = 0.2, compiled: bool = True) -> Occupancy:
    """Sound cover of the states reachable from ``z0`` (a physical or joint state; only its physical part is
    used) in ``1..steps`` steps by sequences whose every control is admissible at the exact state (see the
    module docstring). ``max_nodes``: largest exact frontier; ``time_budget_s``: wall time (s) after which
    the exact phase ends at the next level (None: no limit); ``max_boxes``: boxes per step of the box phase.
    ``extra(lo, hi) -> (n, n_controls) bool``: controls the human may take besides ``U^t`` in each box
    (points: ``lo == hi``), e.g. a fixed behaviour once a goal is reached; it must be True wherever SOME
    state of the box may take the control. Raises ValueError (naming the argument) on bad input and
    where the box phase is needed but the system has no box model. ``compiled``: use the system's compiled
    occupancy where it has one (a box model with ``occupancy``, e.g. the Dubins human's) for
    ``LikelyControls`` with ``delta > 0``, no time budget and ``extra`` None or a :class:`ControlInDisc`
    (same rules, one numba call; False: always the generic code, the reference)."""
    x0 = _check(system, query, z0, steps, max_nodes, time_budget_s, max_boxes)
    steps, max_nodes, max_boxes = int(steps), int(max_nodes), int(max_boxes)
    sd, n_u = system.state_dim, system.n_controls
    box = getattr(system, "box_model", None)
    periods = tuple(box.periods) if box is not None else (None,) * sd
    if compiled and _compiled_applies(box, query, time_budget_s, extra, n_u):
        disc = None if extra is None else (extra.x, extra.y, extra.radius, extra.control)
        levels, exact_steps = box.occupancy(x0, steps, int(query.controls.hypothesis), float(query.controls.delta),
                                            max_nodes, max_boxes, float(initial_scale), COMPILED_TABLE_VERTICES,
                                            BOX_SLACK, disc, COMPILED_TABLE_SUB)
        if exact_steps >= 0:
            return Occupancy(tuple(levels), exact_steps == steps, exact_steps, float(system.dt), periods)
        # some box had no admissible control: the generic code raises its error
    t_end = None if time_budget_s is None else time.perf_counter() + float(time_budget_s)

    def extra_mask(lo, hi):
        m = np.asarray(extra(lo, hi), dtype=bool)
        if m.shape != (lo.shape[0], n_u):
            raise ValueError(f"extra(lo, hi) must return shape ({lo.shape[0]}, {n_u}), got {m.shape}")
        return m

    front = x0[None]
    out = [np.stack([front, front], axis=1)]
    k = 0
    while k < steps:  # exact phase
        if front.shape[0] > max_nodes or (t_end is not None and time.perf_counter() > t_end):
            break
        adm = np.asarray(query.admissible(front, system), dtype=bool)
        if extra is not None:
            adm = adm | extra_mask(front, front)
        parts = [system.next_states(front[adm[:, u]], u) for u in range(n_u) if adm[:, u].any()]
        front = _unique(np.concatenate(parts, axis=0))
        k += 1
        out.append(np.stack([front, front], axis=1))
    exact_steps = k
    if k < steps:
        if box is None:
            raise ValueError(f"forward_occupancy: the exact frontier outgrew max_nodes={max_nodes} at step {k} and "
                             f"system {system.name!r} has no box_model; raise max_nodes or shorten steps")
        out += _box_phase(box, query, front, steps - k, n_u, periods, max_boxes, float(initial_scale),
                          extra_mask if extra is not None else None)
    return Occupancy(tuple(out), exact_steps == steps, exact_steps, float(system.dt), periods)


def _compiled_applies(box, query: Query, time_budget_s, extra, n_u: int) -> bool:
    ctrl = query.controls
    return (box is not None and callable(getattr(box, "occupancy", None)) and isinstance(ctrl, LikelyControls)
            and ctrl.delta > 0 and time_budget_s is None and ctrl.snap_axes is None
            and (query.on_empty == "most-likely" or ctrl.delta * n_u <= 1.0)  # else an empty U^t is an error
            and (extra is None or (isinstance(extra, ControlInDisc) and extra.n_controls == n_u)))


def _box_phase(box, query: Query, front: np.ndarray, steps: int, n_u: int, periods, max_boxes: int, scale: float,
               extra_mask) -> list:
    """``steps`` levels of boxes from the exact frontier ``front`` (see the module docstring). Boxes are
    merged as :mod:`reach.abstraction` merges them (:class:`reach.abstraction._Cells`, no log-odds)."""
    cells = _Cells(box, scale)
    none = np.zeros((front.shape[0], 0))
    lo, hi = cells.normalise(front.copy(), front.copy())
    lo, hi, _ = cells.merge(lo, hi, none, True)
    while lo.shape[0] > max_boxes:
        cells.scale *= 2
        lo, hi, _ = cells.merge(lo, hi, np.zeros((lo.shape[0], 0)), True)
    ctrl = query.controls
    out = []
    for _ in range(steps):
        allowed = _allowed(box, ctrl, lo, hi, n_u)
        if extra_mask is not None:
            allowed |= extra_mask(lo, hi)
        los, his = [], []
        for u in range(n_u):
            rows = np.flatnonzero(allowed[:, u])
            if rows.size:
                a, b = box.step_box(lo[rows], hi[rows], u)
                los.append(a - BOX_SLACK)
                his.append(b + BOX_SLACK)
        if not los:
            raise AbstractionUnavailable("no control is admissible in some box (empty U^t everywhere)")
        lo, hi = np.concatenate(los), np.concatenate(his)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise AbstractionUnavailable("the box model returned non-finite boxes")
        lo, hi = cells.normalise(lo, hi)
        lo, hi, _ = cells.merge(lo, hi, np.zeros((lo.shape[0], 0)), True)
        while lo.shape[0] > max_boxes:
            cells.scale *= 2
            lo, hi, _ = cells.merge(lo, hi, np.zeros((lo.shape[0], 0)), True)
        out.append(np.stack([lo, hi], axis=1))
    return out


def _allowed(box, ctrl, lo: np.ndarray, hi: np.ndarray, n_u: int) -> np.ndarray:
    """Controls admissible at SOME state of each box: an upper bound of ``P(u | x; g)`` over the box reaches
    delta, or ``U^t`` may be empty in the box and ``u`` may be the most likely control there (the box
    model's ``allowed_box(lo, hi, g, delta)`` where it has one: e.g. a per-cell table)."""
    allowed = np.ones((lo.shape[0], n_u), dtype=bool)
    if isinstance(ctrl, LikelyControls) and ctrl.delta > 0 and hasattr(box, "allowed_box"):
        # boxes over many cells: the table (a look-up; the vertex sweep grows with the cells); the others: the
        # bound over the box itself, tighter where a box covers only parts of its cells
        res = np.asarray(box.resolution, dtype=np.float64)
        big = np.prod(np.floor((hi - lo) / res) + 2.0, axis=1) > TABLE_VERTICES
        if big.any():
            allowed[big] = np.asarray(box.allowed_box(lo[big], hi[big], int(ctrl.hypothesis), float(ctrl.delta)),
                                      dtype=bool)
        if (~big).any():
            allowed[~big] = _bound_allowed(box, ctrl, lo[~big], hi[~big])
        return allowed
    if isinstance(ctrl, LikelyControls) and ctrl.delta > 0:
        return _bound_allowed(box, ctrl, lo, hi)
    return allowed


def _bound_allowed(box, ctrl, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """:func:`_allowed` from the box model's bound of ``log P`` over each whole box."""
    h = int(ctrl.hypothesis)
    lp_lo, lp_hi = box.log_likelihood_box(lo, hi)
    if not 0 <= h < lp_hi.shape[2]:
        raise ValueError(f"hypothesis must be in [0, {lp_hi.shape[2] - 1}], got {h}")
    return allowed_in_boxes(lp_lo, lp_hi, h, ctrl.delta)
