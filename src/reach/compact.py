"""Memory-lean backward solve for a log-odds Bayes learner over three hypotheses (two estimate axes).

:func:`solve_compact` never stores per-node estimate stencils or all layers: the log-odds update is
one shift per (cell, control) and two float32 layers are kept in flight. Two schemes:

* ``scheme="value"``: the recurrence of :func:`reach.solve` (multilinear interpolation of the value,
  next estimates clamped onto their axes, next physical states clipped); the result is the
  **first-hit map** (uint8, steps to go at which ``V <= tol`` first holds at each node; 255 = not within
  the horizon) and an arrival-time map (uint16). Memory about ``11 bytes x states``.
* ``scheme="arrival"``: the recurrence interpolates the **arrival time** instead
  (:func:`reach.logodds_kernels.backup_arrival2`): ``tau = 0`` in the target, else the worst (``max``)
  or best (``min``) over admissible controls of the exact fraction of the step at which the target is
  entered (when the next state is in it) or ``1 + tau(next)``; ``ceil(tau)`` is the first-hit step. It
  varies about linearly along trajectories, so it diffuses far less than the value's level set (docs/three-way.md,
  "Three-way intent": within one step of exact search where the value scheme was up to 6 steps late).
  Memory ``8 bytes x states`` while iterating, then the same two maps.

Point queries between nodes (:meth:`CompactSolution.ttl`): for ``scheme="value"`` by default the
**largest** first-hit step over the stencil corners: every corner has reached the target by then, so the
interpolated value has too; the answer is an upper bound (the safe side for a worst-case TTL) of the
float32 TTL that :func:`reach.solve` would give. ``point_query="arrival"`` instead interpolates the
corners' arrival times and rounds up: closer to the float32 TTL off the nodes but not a bound. For
``scheme="arrival"`` the default is ``"arrival"``: ``ceil`` of the interpolated arrival map, the
recurrence's own interpolation. ``probes=`` (value scheme) records the float32 interpolated TTL at
given points during the solve, to measure both.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from . import logodds_kernels as lk
from .grid import Grid
from .learners import BayesLearner
from .query import BeliefTarget, Query
from .solve import SolveStats, _logodds_shifts, _rows
from .system import JointSystem

WMIN = 1e-9  # stencil corners with a weight below this are ignored by point queries


@dataclass
class CompactSolution:
    """First-hit map of a solve (see module docstring); answers TTL and action queries."""

    grid: Grid
    hit: np.ndarray  # (states,) uint8 steps to go of the first V <= tol; 255 = never
    steps: int
    dt: float
    strategy: str
    tol: float
    stats: SolveStats
    config: dict
    arrival: Optional[np.ndarray] = None  # (states,) uint16 arrival times, 1/256 steps (where hit)
    point_query: str = "corner-max"  # "corner-max" (upper bound, default) | "arrival" (interpolated arrival time)
    probe_points: Optional[np.ndarray] = None  # (P, ndim)
    probe_ttl_steps: Optional[np.ndarray] = None  # (P,) float32-interpolated TTL steps (-1 never)
    system: Optional[JointSystem] = None
    query: Optional[Query] = None
    mode: str = field(default="linear")

    def ttl_steps(self, z0: np.ndarray, point_query: Optional[str] = None) -> np.ndarray:
        """Steps to learn from each row of ``z0``; -1 = never. ``point_query`` (default the solution's):
        ``"arrival"``: ceil of the interpolated arrival times of the stencil corners; ``"corner-max"``:
        the largest corner first-hit step (an upper bound of the float32 interpolated TTL)."""
        z0 = _rows(z0, self.grid.ndim, "z0")
        idx, w, _ = self.grid.stencil(z0, "linear")
        mode = point_query or self.point_query
        if mode not in ("arrival", "corner-max"):
            raise ValueError(f"point_query must be 'arrival' or 'corner-max', got {mode!r}")
        if mode == "arrival" and self.arrival is not None and self.config.get("scheme") == "arrival":
            k = lk.arrival_interp(self.arrival, np.ascontiguousarray(idx), np.ascontiguousarray(w), self.steps)
        elif mode == "arrival" and self.arrival is not None:
            k = lk.arrival_hit(self.hit, self.arrival, np.ascontiguousarray(idx), np.ascontiguousarray(w), WMIN)
        else:
            k = lk.corner_max_hit(self.hit, np.ascontiguousarray(idx), np.ascontiguousarray(w), WMIN)
        return np.where(k >= lk.NEVER, -1, k)

    def ttl(self, z0: np.ndarray) -> np.ndarray:
        """Time to learn (s) from each row of ``z0``; ``inf`` where not within the horizon."""
        k = self.ttl_steps(z0)
        return np.where(k >= 0, k * self.dt, np.inf)

    def ttl_map(self) -> np.ndarray:
        """TTL (s) at every grid node, shaped like the grid; ``inf`` where not within the horizon."""
        k = self.hit.astype(np.float64)
        return np.where(self.hit < lk.NEVER, k * self.dt, np.inf).reshape(self.grid.shape)

    def action_values(self, z: np.ndarray, steps_to_go: int) -> np.ndarray:
        """Steps to learn from ``f(z, u)`` per control (N, n_u): ``inf`` beyond ``steps_to_go - 1``
        steps, NaN where ``u`` is not admissible."""
        if self.system is None or self.query is None:
            raise ValueError("this solution has no system/query attached: pass system= and query= to load()")
        if not 1 <= steps_to_go <= self.steps:
            raise ValueError(f"steps_to_go must be in [1, {self.steps}], got {steps_to_go}")
        z = _rows(z, self.grid.ndim, "z")
        sysm = self.system
        adm = self.query.admissible(z[:, : sysm.state_dim], sysm)
        out = np.full((z.shape[0], sysm.n_controls), np.nan)
        for u in range(sysm.n_controls):
            k = self.ttl_steps(sysm.step(z, u)).astype(float)
            k[(k < 0) | (k > steps_to_go - 1)] = np.inf
            out[:, u] = np.where(adm[:, u], k, np.nan)
        return out

    def optimal_action(self, z: np.ndarray, steps_to_go: int) -> np.ndarray:
        """Time-optimal control per row: ``min`` picks the soonest next TTL, ``max`` the latest;
        ties go to the lowest control index (the map holds no values to break them further)."""
        t = self.action_values(z, steps_to_go)
        key = np.where(np.isnan(t), np.inf, t if self.strategy == "min" else -t)
        return np.argmin(key, axis=1).astype(np.int64)

    def save(self, path) -> None:
        meta = {"grid": self.grid.to_dict(), "steps": self.steps, "dt": self.dt, "strategy": self.strategy,
                "tol": self.tol, "stats": self.stats.to_dict(), "config": self.config}
        arrays = {"hit": self.hit, "meta": np.array(json.dumps(meta))}
        if self.arrival is not None:
            arrays["arrival"] = self.arrival
        if self.probe_points is not None:
            arrays.update(probe_points=self.probe_points, probe_ttl_steps=self.probe_ttl_steps)
        from .solve import sealed_meta

        data = {k: v for k, v in arrays.items() if k != "meta"}
        arrays["meta"] = np.array(json.dumps(sealed_meta(meta, data)))
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)

    @classmethod
    def load(cls, path, system: Optional[JointSystem] = None, query: Optional[Query] = None) -> "CompactSolution":
        """Load a saved solution; :class:`reach.solve.SolutionFileError` if it is damaged (configuration
        hash, array checksums) or was computed for another ``query``."""
        from .solve import SolutionFileError, check_sealed

        try:
            with np.load(path, allow_pickle=False) as d:
                meta = json.loads(str(d["meta"]))
                data = {k: d[k] for k in d.files if k != "meta"}
        except Exception as e:  # noqa: BLE001 - truncated, empty, not an npz
            raise SolutionFileError(f"solution file {path}: damaged ({type(e).__name__}: {e})") from None
        check_sealed(str(path), meta, data, query)
        hit, arr = data["hit"], data.get("arrival")
        pp, pt = data.get("probe_points"), data.get("probe_ttl_steps")
        pq = "arrival" if meta["config"].get("scheme") == "arrival" else "corner-max"
        return cls(Grid.from_dict(meta["grid"]), hit, int(meta["steps"]), float(meta["dt"]), meta["strategy"],
                   float(meta["tol"]), SolveStats(**meta["stats"]), meta["config"], arr, pq, pp, pt,
                   system, query)


def solve_compact(system: JointSystem, grid: Grid, query: Query, steps: int, *, tol: float = 0.0,
                  probes: Optional[np.ndarray] = None, config: Optional[dict] = None,
                  progress: bool = False, clamp: str = "ratio", scheme: str = "value",
                  cap: Optional[float] = None, extra_steps: int = 0) -> CompactSolution:
    """Backward solve for a log-odds :class:`BayesLearner` over 3 hypotheses (2 estimate axes),
    multilinear interpolation, target a :class:`BeliefTarget`; ``steps`` <= 254 steps of
    ``system.dt`` s. Same recurrence and stencils as :func:`reach.solve` (``out_of_grid="clip"``),
    except that with ``clamp="ratio"`` (default) a next estimate beyond the upper end of an axis is
    moved down equally in both coordinates first (keeping ``log b1 / b2``; see
    :func:`reach.logodds_kernels.backup_logodds2`); ``clamp="box"`` clamps per axis like
    :func:`reach.solve`."""
    _check_compact(system, grid, query, steps, tol, clamp, scheme, probes)
    t0 = time.perf_counter()
    p = _compact_tables(system, grid, query)
    t1 = time.perf_counter()
    if scheme == "arrival":
        return _solve_arrival(system, grid, query, int(steps), float(tol), config, progress, clamp, cap, extra_steps, t0, t1,
                              p)
    return _solve_value(system, grid, query, int(steps), float(tol), probes, config, progress, clamp, t0, t1, p)


def _check_compact(system: JointSystem, grid: Grid, query: Query, steps: int, tol: float, clamp: str, scheme: str,
                   probes: Optional[np.ndarray]) -> None:
    """The arguments of :func:`solve_compact` (ValueError naming the field)."""
    if clamp not in ("ratio", "box"):
        raise ValueError(f"clamp must be 'ratio' or 'box', got {clamp!r}")
    if scheme not in ("value", "arrival"):
        raise ValueError(f"scheme must be 'value' or 'arrival', got {scheme!r}")
    if scheme == "arrival" and probes is not None:
        raise ValueError("probes= records interpolated values: it needs scheme='value'")
    learner = system.learner
    if type(learner) is not BayesLearner or learner.coords != "logodds":
        raise ValueError("solve_compact needs a BayesLearner with coords='logodds'")
    if grid.estimate_dim != 2 or system.estimate_dim != 2:
        raise ValueError(f"solve_compact needs 2 estimate axes (3 hypotheses), got {grid.estimate_dim}")
    if grid.state_dim != system.state_dim:
        raise ValueError(f"grid has state_dim={grid.state_dim} but the system has {system.state_dim}")
    if not isinstance(query.target, BeliefTarget):
        raise ValueError("solve_compact needs a BeliefTarget (a target that depends on the estimate only)")
    if int(steps) != steps or not 1 <= steps < lk.NEVER:
        raise ValueError(f"horizon steps must be an integer in [1, {lk.NEVER - 1}], got {steps}")
    if not np.isfinite(tol):
        raise ValueError("tol must be finite")
    e_axes = grid.estimate_axes
    if any(a.periodic or a.n < 2 for a in e_axes):
        raise ValueError("estimate axes must be bounded with at least 2 nodes")


def _compact_tables(system: JointSystem, grid: Grid, query: Query) -> dict:
    """Physical stencils per control, log-odds shifts, admissible sets and the target on the estimate
    nodes: the tables both schemes of :func:`solve_compact` iterate on."""
    learner = system.learner
    e_axes = grid.estimate_axes
    X = grid.physical_grid_points()
    E = grid.estimate_grid_points()
    n_x, n_e, n_u, d = X.shape[0], E.shape[0], system.n_controls, grid.state_dim
    n_c = 1 << d
    pidx = np.empty((n_x, n_u, n_c), dtype=np.int32)
    pw = np.empty((n_x, n_u, n_c), dtype=np.float32)
    pout = np.empty((n_x, n_u), dtype=bool)
    for u in range(n_u):
        idx, w, outside = grid.stencil(system.next_states(X, u), "linear", axes=slice(0, d))
        pidx[:, u, :], pw[:, u, :], pout[:, u] = idx, w, outside
    sh = _logodds_shifts(learner, X, E, n_u)
    if sh is None:
        raise ValueError("the learner's update is not a pure log-odds shift")
    shifts = np.ascontiguousarray(np.stack(sh, axis=1))  # (n_x, n_u, 2)
    adm = np.ascontiguousarray(query.admissible(X, system), dtype=bool)
    z_e = np.hstack([np.broadcast_to(X[:1], (n_e, d)), E])
    l_e = np.asarray(query.target(z_e, system), dtype=np.float64).astype(np.float32)
    nodes = [np.ascontiguousarray(a.nodes, dtype=np.float64) for a in e_axes]
    lo = np.array([a.lo for a in e_axes], dtype=np.float64)
    sp = np.array([a.spacing for a in e_axes], dtype=np.float64)
    # clamped next estimates, counted as reach.solve does: every (node, control) pair
    inside = []
    for a_i, a in enumerate(e_axes):
        t = (nodes[a_i][None, None, :] + shifts[:, :, a_i : a_i + 1] - lo[a_i]) / sp[a_i]
        inside.append(((t >= -1e-9) & (t <= a.n - 1 + 1e-9)).sum(axis=2))
    e_out = int((n_e - inside[0] * inside[1]).sum())
    return dict(pidx=pidx, pw=pw, pout=pout, shifts=shifts, adm=adm, l_e=l_e, nodes=nodes,
                lo=lo, sp=sp, e_out=e_out, n_x=n_x, n_e=n_e)


def _solve_value(system, grid, query, steps, tol, probes, config, progress, clamp, t0, t1, p) -> CompactSolution:
    """``scheme="value"`` of :func:`solve_compact`: the value recurrence on the compact tables ``p``."""
    pidx, pw, pout, shifts, adm, l_e = p["pidx"], p["pw"], p["pout"], p["shifts"], p["adm"], p["l_e"]
    nodes, lo, sp, e_out, n_x, n_e = p["nodes"], p["lo"], p["sp"], p["e_out"], p["n_x"], p["n_e"]
    n_s = n_x * n_e
    v_a = np.empty(n_s, dtype=np.float32)
    v_b = np.empty(n_s, dtype=np.float32)
    v_a.reshape(n_x, n_e)[:] = l_e[None, :]
    hit = np.full(n_s, lk.NEVER, dtype=np.uint8)
    hit[np.tile(l_e <= tol, n_x)] = 0
    arrival = np.zeros(n_s, dtype=np.uint16)
    pidx_, pw_, pp = None, None, None
    probe_vals = None
    if probes is not None:
        pp = _rows(probes, grid.ndim, "probes")
        pidx_, pw_, _ = grid.stencil(pp, "linear")
        probe_vals = np.empty((steps + 1, pp.shape[0]))
        probe_vals[0] = (v_a[pidx_] * pw_).sum(axis=1)
    maximize = query.strategy == "max"
    it = range(1, int(steps) + 1)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="5-D backward solve", unit="step", leave=False)
    for k in it:
        lk.backup_logodds2(v_a, l_e, v_b, hit, arrival, k, np.float32(tol), pidx, pw, shifts, nodes[0], nodes[1], lo, sp,
                           adm, maximize, clamp == "ratio")
        v_a, v_b = v_b, v_a
        if probe_vals is not None:
            probe_vals[k] = (v_a[pidx_] * pw_).sum(axis=1)
    t2 = time.perf_counter()
    probe_ttl = None
    if probe_vals is not None:
        from .kernels import first_hit
        probe_ttl = first_hit(np.ascontiguousarray(probe_vals), float(tol))
    stats = SolveStats(solve_s=t2 - t1, precompute_s=t1 - t0, backups=int(steps) * int(adm.sum()) * n_e,
                       physical_out_of_grid=int((adm & pout).sum()) * n_e, estimate_out_of_grid=e_out,
                       excluded_controls=0)
    cfg = {"system": system.describe(), "query": query.describe(), "steps": int(steps), "mode": "linear",
           "out_of_grid": "clip", "solver": "compact", "clamp": clamp}
    if config:
        cfg["user"] = config
    return CompactSolution(grid, hit, int(steps), float(system.dt), query.strategy, float(tol), stats, cfg,
                           arrival, "corner-max", pp, probe_ttl, system, query)


def _solve_arrival(system, grid, query, steps, tol, config, progress, clamp, cap, extra, t0, t1, p) -> CompactSolution:
    """``scheme="arrival"`` of :func:`solve_compact`: iterate the arrival-time recurrence
    (:func:`reach.logodds_kernels.backup_arrival2`) ``steps + extra`` times from ``tau = cap`` off the
    target (default ``cap = steps + extra + 1``); arrival times beyond ``steps`` are kept in the map
    (they enter the interpolation) but count as "not within the horizon"."""
    if isinstance(extra, bool) or int(extra) != extra or not 0 <= extra <= 250 - steps:
        raise ValueError(f"extra_steps must be an integer in [0, {250 - steps}], got {extra!r}")
    extra = int(extra)
    cap = float(steps + extra + 1) if cap is None else float(cap)
    if not (np.isfinite(cap) and steps + extra < cap <= 255.0):
        raise ValueError(f"cap must be a number in (steps + extra_steps, 255] = ({steps + extra}, 255], got {cap}")
    n_x, n_e, l_e = p["n_x"], p["n_e"], p["l_e"]
    n_s = n_x * n_e
    t_a = np.empty(n_s, dtype=np.float32)
    t_b = np.empty(n_s, dtype=np.float32)
    t_a.reshape(n_x, n_e)[:] = np.where(l_e <= tol, np.float32(0.0), np.float32(cap))[None, :]
    tg = query.target
    it = range(1, steps + extra + 1)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="5-D arrival-time solve", unit="step", leave=False)
    for _ in it:
        lk.backup_arrival2(t_a, l_e, t_b, np.float64(tol), np.float64(cap), int(tg.hypothesis), float(tg.confidence),
                           p["pidx"], p["pw"], p["shifts"], p["nodes"][0], p["nodes"][1], p["lo"], p["sp"], p["adm"],
                           query.strategy == "max", clamp == "ratio")
        t_a, t_b = t_b, t_a
    del t_b
    hit = np.empty(n_s, dtype=np.uint8)
    arrival = np.empty(n_s, dtype=np.uint16)
    lk.arrival_maps(t_a, steps, hit, arrival)
    del t_a
    t2 = time.perf_counter()
    adm = p["adm"]
    stats = SolveStats(solve_s=t2 - t1, precompute_s=t1 - t0, backups=(steps + extra) * int(adm.sum()) * n_e,
                       physical_out_of_grid=int((adm & p["pout"]).sum()) * n_e, estimate_out_of_grid=p["e_out"],
                       excluded_controls=0)
    cfg = {"system": system.describe(), "query": query.describe(), "steps": steps, "mode": "linear",
           "out_of_grid": "clip", "solver": "compact", "clamp": clamp, "scheme": "arrival", "cap": cap,
           "extra_steps": extra}
    if config:
        cfg["user"] = config
    return CompactSolution(grid, hit, steps, float(system.dt), query.strategy, tol, stats, cfg, arrival, "arrival",
                           None, None, system, query)
