"""Backward solve of the discrete-time reach recurrence and the result object.

    V^T(z) = l(z),   V^t(z) = min{ l(z), opt_{u in U^t(x)} V^{t+1}(f(z, u)) },   opt = min | max

Values are stored by *steps to go*: ``values[k] = V^{T-k}`` (so ``values[0] = l``), and
``TTL(z0) = dt * min{k : V^{T-k}(z0) <= tol}`` (``inf`` when not within the horizon).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from . import kernels
from .grid import Grid, _check_mode
from .learners import BayesLearner
from .query import Query
from .system import JointSystem

OUT_OF_GRID = ("clip", "exclude")
_CHUNK = 1 << 20


@dataclass
class Transitions:
    """Precomputed next-state stencils of a system on a grid (reused by all backups and queries)."""

    pidx: np.ndarray  # (n_x, n_u, n_c) int32 physical corner cells
    pw: np.ndarray  # (n_x, n_u, n_c) float32 weights
    eidx: np.ndarray  # (n_x, n_u, n_e) int32 base estimate node
    ew: np.ndarray  # (n_x, n_u, n_e, n_k) float32 weights
    eoff: np.ndarray  # (n_k,) int32 offsets of estimate corners
    physical_outside: np.ndarray  # (n_x, n_u) bool: next physical state left a bounded axis
    estimate_outside: int  # count of (node, control) pairs whose next estimate was clamped


def build_transitions(system: JointSystem, grid: Grid, mode: str = "linear") -> Transitions:
    """Next-state stencils of every (node, control): physical part per cell, estimate part per node.

    The learner's next estimate is computed for every (cell, estimate node, control): from one shift
    per (cell, control) for a log-odds Bayes learner (its update does not depend on the estimate),
    otherwise node by node with the Bayes likelihood evaluated once per cell. The estimate stencils
    are formed by a compiled helper that performs the same floating-point operations as
    :meth:`reach.Grid.stencil`: the tables are identical to stencils of the learner's updates.
    """
    _check_mode(mode)
    if system.state_dim != grid.state_dim or system.estimate_dim != grid.estimate_dim:
        raise ValueError(
            f"grid has state_dim={grid.state_dim}, estimate_dim={grid.estimate_dim} but the system has "
            f"state_dim={system.state_dim}, estimate_dim={system.estimate_dim}"
        )
    if any(a.periodic for a in grid.estimate_axes):
        raise ValueError("estimate axes must be bounded (periodic estimate axes are not supported)")
    X = grid.physical_grid_points()
    E = grid.estimate_grid_points()
    n_x, n_e, n_u = X.shape[0], E.shape[0], system.n_controls
    d = grid.state_dim
    n_c = 1 if mode == "nearest" else 1 << d
    n_k = 1 if mode == "nearest" else 1 << grid.estimate_dim
    pidx = np.empty((n_x, n_u, n_c), dtype=np.int32)
    pw = np.empty((n_x, n_u, n_c), dtype=np.float32)
    pout = np.empty((n_x, n_u), dtype=bool)
    for u in range(n_u):
        xn = system.next_states(X, u)
        idx, w, outside = grid.stencil(xn, mode, axes=slice(0, d))
        pidx[:, u, :], pw[:, u, :], pout[:, u] = idx, w, outside
    eidx = np.empty((n_x, n_u, n_e), dtype=np.int32)
    ew = np.empty((n_x, n_u, n_e, n_k), dtype=np.float32)
    e_axes = grid.estimate_axes
    e_shape = grid.shape[d:]
    strides = [int(np.prod(e_shape[k + 1 :])) for k in range(len(e_shape))]
    de = grid.estimate_dim
    eoff = np.array(
        [sum(strides[k] for k in range(de) if (c >> (de - 1 - k)) & 1) for c in range(n_k)], dtype=np.int32
    )
    st_args = (np.array([a.lo for a in e_axes]), np.array([a.spacing for a in e_axes]),
               np.array([a.n for a in e_axes], dtype=np.int64), np.array(strides, dtype=np.int64), mode == "linear")
    learner = system.learner
    no_q, no_shift = np.empty((0, 0, de)), np.empty((0, de))
    shifts = _logodds_shifts(learner, X, E, n_u)
    e_out = 0
    if shifts is not None:
        for u in range(n_u):
            e_out += int(kernels.estimate_stencils(no_q, E, shifts[u], *st_args, eidx[:, u], ew[:, u]))
        return Transitions(pidx, pw, eidx, ew, eoff, pout, e_out)
    # A Bayes learner's likelihood depends on the physical cell only: it is evaluated once per cell
    # and chunk (not once per node and control) and handed to an unchanged copy of the learner.
    bayes = type(learner) is BayesLearner  # a subclass may hold more state
    cells_per_chunk = max(1, _CHUNK // n_e)
    for start in range(0, n_x, cells_per_chunk):
        stop = min(n_x, start + cells_per_chunk)
        m = (stop - start) * n_e
        xs = np.repeat(X[start:stop], n_e, axis=0)
        es = np.tile(E, (stop - start, 1))
        upd = learner.update
        if bayes:
            upd = _with_likelihood(learner, _CellLikelihood(learner.likelihood, X[start:stop], xs)).update
        for u in range(n_u):
            en = upd(es, xs, u)
            en = np.asarray(en, dtype=np.float64)
            if en.shape != (m, de):
                raise ValueError(f"learner update returned shape {en.shape}, expected {(m, de)} (control {u})")
            if not np.all(np.isfinite(en)):
                raise ValueError(f"learner update returned NaN or infinite estimates (control {u})")
            # the same stencils as grid.stencil(en, mode, axes=slice(d, None)), compiled
            q = np.ascontiguousarray(en).reshape(stop - start, n_e, de)
            e_out += int(kernels.estimate_stencils(q, E, no_shift, *st_args, eidx[start:stop, u],
                                                     ew[start:stop, u]))
    return Transitions(pidx, pw, eidx, ew, eoff, pout, e_out)


def _logodds_shifts(learner, X: np.ndarray, E: np.ndarray, n_u: int) -> Optional[list]:
    """Per-(cell, control) shifts ``e' - e`` of a log-odds :class:`BayesLearner`, or ``None``.

    Its update is ``e' = e + (log P(u|x;theta_k) - log P(u|x;theta_K))``, independent of ``e``
    (learners.py), so the shift is computed once per cell from ``e = 0`` and ``e_nodes + shift`` is
    the same floating-point sum as the update of every node. Checked exactly at the first and last
    estimate node of every cell; any difference (a changed or subclassed learner) returns ``None``
    and the caller updates every node.
    """
    if type(learner) is not BayesLearner or learner.coords != "logodds":
        return None
    n_x, de = X.shape[0], E.shape[1]
    learner = _with_likelihood(learner, _CellLikelihood(learner.likelihood, X, X))  # evaluated once
    shifts = []
    for u in range(n_u):
        sh = np.asarray(learner.update(np.zeros((n_x, de)), X, u), dtype=np.float64)
        if sh.shape != (n_x, de) or not np.all(np.isfinite(sh)):
            return None
        for node in (E[0], E[-1]):
            probe = learner.update(np.broadcast_to(node, (n_x, de)).copy(), X, u)
            if not np.array_equal(probe, node[None, :] + sh):
                return None
        shifts.append(np.ascontiguousarray(sh))
    return shifts


def _with_likelihood(learner: BayesLearner, likelihood) -> BayesLearner:
    """A copy of ``learner`` with another likelihood function (the learner itself if that fails)."""
    try:
        return dataclasses.replace(learner, likelihood=likelihood)
    except (TypeError, ValueError):
        return learner


class _CellLikelihood:
    """A likelihood evaluated once on the physical cells of a chunk and repeated for their estimate
    nodes. Called with the repeated array ``xs`` it was made for, it returns the cached values; with
    any other array it defers to the user's function."""

    def __init__(self, fn, cells: np.ndarray, xs: np.ndarray):
        self.fn, self.xs = fn, xs
        p = np.asarray(fn(cells), dtype=np.float64)
        self.p = np.repeat(p, xs.shape[0] // max(1, cells.shape[0]), axis=0) if p.ndim == 3 and p.shape[0] == cells.shape[0] else None

    def __call__(self, x):
        return self.p if (x is self.xs and self.p is not None) else self.fn(x)


@dataclass
class SolveStats:
    solve_s: float
    precompute_s: float
    backups: int
    physical_out_of_grid: int
    estimate_out_of_grid: int
    excluded_controls: int

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class Trajectory:
    """An optimal rollout with the exact (non-grid) dynamics and learner."""

    states: np.ndarray  # (n+1, ndim) joint states
    controls: np.ndarray  # (n,) control indices
    values: np.ndarray  # (n+1,) interpolated value with the steps to go at each step
    reached_step: Optional[int]  # first step with l(z) <= 0 along the rollout (None: never)
    dt: float

    @property
    def times_s(self) -> np.ndarray:
        return self.dt * np.arange(len(self.states))


@dataclass
class Solution:
    """A solved value function with everything later queries need.

    ``values[k]`` is ``V^{T-k}`` on the grid nodes, float32, shape ``(steps+1, states)``.
    ``system`` and ``query`` are needed for actions and trajectories; a loaded solution without them
    still answers TTL queries.
    """

    grid: Grid
    values: np.ndarray
    dt: float
    mode: str
    strategy: str
    tol: float
    stats: SolveStats
    config: dict
    system: Optional[JointSystem] = None
    query: Optional[Query] = None
    _adm_cache: dict = field(default_factory=dict, repr=False)

    @property
    def steps(self) -> int:
        return self.values.shape[0] - 1

    # ---- TTL -----------------------------------------------------------------------------------
    def values_at(self, z0: np.ndarray) -> np.ndarray:
        """Interpolated ``V^{T-k}(z0)`` for every ``k``: shape ``(steps+1, N)``."""
        z0 = _rows(z0, self.grid.ndim, "z0")
        idx, w, _ = self.grid.stencil(z0, self.mode)
        return np.einsum("tnc,nc->tn", self.values[:, idx], w)

    def ttl_steps(self, z0: np.ndarray) -> np.ndarray:
        """Steps to learn from each row of ``z0``; ``-1`` where not within the horizon.

        A compiled point kernel (tens of microseconds per state) answers every row whose interpolated
        values all stay more than 1e-9 from ``tol``; the others go through :meth:`values_at`, so the
        answer is the same as the reference path's."""
        from .point_kernels import grid_first_hit

        z0 = _rows(z0, self.grid.ndim, "z0")
        if self.values.dtype == np.float32 and self.values.flags.c_contiguous:
            if getattr(self, "_pt_args", None) is None:
                a = self.grid.axes
                shape = [ax.n for ax in a]
                self._pt_args = (np.array([ax.lo for ax in a]), np.array([ax.spacing for ax in a]),
                                 np.array(shape, dtype=np.int64), np.array([ax.periodic for ax in a]),
                                 np.array([int(np.prod(shape[k + 1:])) for k in range(len(a))], dtype=np.int64))
            k = grid_first_hit(self.values, *self._pt_args, z0, float(self.tol), self.mode == "nearest", 1e-9)
            redo = k == -2
            if redo.any():
                k[redo] = kernels.first_hit(np.ascontiguousarray(self.values_at(z0[redo])), self.tol)
            return k
        return kernels.first_hit(np.ascontiguousarray(self.values_at(z0)), self.tol)

    def ttl(self, z0: np.ndarray) -> np.ndarray:
        """Time to learn (s) from each row of ``z0``; ``inf`` where not within the horizon (never 0)."""
        k = self.ttl_steps(z0)
        return np.where(k >= 0, k * self.dt, np.inf)

    def ttl_map(self) -> np.ndarray:
        """TTL (s) at every grid node, shaped like the grid; ``inf`` where not within the horizon."""
        k = kernels.first_hit(self.values, self.tol)
        return np.where(k >= 0, k * self.dt, np.inf).reshape(self.grid.shape)

    # ---- actions and trajectories ---------------------------------------------------------------------
    def _require_model(self) -> tuple[JointSystem, Query]:
        if self.system is None or self.query is None:
            raise ValueError("this solution has no system/query attached (loaded from disk?): pass system= and query= to load()")
        return self.system, self.query

    def action_values(self, z: np.ndarray, steps_to_go: int) -> tuple[np.ndarray, np.ndarray]:
        """For each control: steps to learn from ``f(z, u)`` and the value ``V^{T-k+1}(f(z, u))``.

        ``k = steps_to_go``. Returns ``(ttl_next (N, n_u), value_next (N, n_u))``; the next TTL is
        ``inf`` where not within ``k - 1`` steps, and both are NaN where ``u`` is not admissible.
        """
        system, query = self._require_model()
        if not 1 <= steps_to_go <= self.steps:
            raise ValueError(f"steps_to_go must be in [1, {self.steps}], got {steps_to_go}")
        z = _rows(z, self.grid.ndim, "z")
        adm = query.admissible(z[:, : system.state_dim], system)
        ttl = np.full((z.shape[0], system.n_controls), np.nan)
        val = np.full((z.shape[0], system.n_controls), np.nan)
        for u in range(system.n_controls):
            zn = system.step(z, u)
            va = self.values_at(zn)
            k = kernels.first_hit(np.ascontiguousarray(va[:steps_to_go]), self.tol).astype(float)
            k[k < 0] = np.inf
            ttl[:, u] = np.where(adm[:, u], k, np.nan)
            val[:, u] = np.where(adm[:, u], va[steps_to_go - 1], np.nan)
        return ttl, val

    def optimal_action(self, z: np.ndarray, steps_to_go: int) -> np.ndarray:
        """Time-optimal control per row with ``steps_to_go`` steps left: the cooperative human
        (``min``) picks the control whose next state learns soonest, the adversarial one (``max``)
        the latest (escaping the horizon if it can); ties are broken by the value
        ``V^{T-k+1}(f(z,u))`` (deeper in / farther from the target), then by the lowest index."""
        ttl, val = self.action_values(z, steps_to_go)
        sign = 1.0 if self.strategy == "min" else -1.0
        bad = np.isnan(ttl)
        key_t = np.where(bad, np.inf, sign * ttl)
        key_v = np.where(bad, np.inf, sign * val)
        out = np.empty(ttl.shape[0], dtype=np.int64)
        for i in range(ttl.shape[0]):
            out[i] = np.lexsort((np.arange(ttl.shape[1]), key_v[i], key_t[i]))[0]
        return out

    def trajectory(self, z0: np.ndarray, steps: Optional[int] = None, stop_at_target: bool = True) -> Trajectory:
        """Roll out the optimal policy from one joint state with the exact dynamics and learner."""
        system, query = self._require_model()
        z = _rows(z0, self.grid.ndim, "z0")
        if z.shape[0] != 1:
            raise ValueError("trajectory takes one initial state")
        n = self.steps if steps is None else int(steps)
        if not 1 <= n <= self.steps:
            raise ValueError(f"steps must be in [1, {self.steps}], got {steps}")
        states, controls, vals = [z[0].copy()], [], []
        reached = None
        for j in range(n):
            if query.target(z, system)[0] <= self.tol:
                reached = j
                if stop_at_target:
                    break
            k = n - j
            vals.append(float(self.values_at(z)[k][0]))
            u = int(self.optimal_action(z, k)[0])
            controls.append(u)
            z = system.step(z, u)
            states.append(z[0].copy())
        if reached is None and query.target(z, system)[0] <= self.tol:
            reached = len(states) - 1
        vals.append(float(self.values_at(z)[max(0, n - len(controls))][0]))
        return Trajectory(np.array(states), np.array(controls, dtype=np.int64), np.array(vals), reached, self.dt)

    def outside_grid(self, z0: np.ndarray) -> np.ndarray:
        """Which rows of ``z0`` lie outside the grid's box on a bounded axis: ``(N,)`` bool.

        Every query (``values_at``, ``ttl``, ``ttl_steps``, actions) clamps such a state onto the box
        and answers for the clamped state; periodic axes (headings) wrap and are never outside. Check
        this where a caller's states may leave the analysed region."""
        _idx, _w, outside = self.grid.stencil(_rows(z0, self.grid.ndim, "z0"), self.mode)
        return np.asarray(outside, dtype=bool)

    # ---- storage ------------------------------------------------------------------------------------
    def save(self, path) -> None:
        """Save values, grid and full configuration (``.npz``), with a content hash of the configuration
        (``meta["config_hash"]``, see :func:`solution_config_hash`) that :meth:`load` checks."""
        meta = {"grid": self.grid.to_dict(), "dt": self.dt, "mode": self.mode, "strategy": self.strategy,
                "tol": self.tol, "stats": self.stats.to_dict(), "config": self.config}
        meta = json.loads(json.dumps(meta))
        meta["config_hash"] = solution_config_hash(meta)
        meta["values_sha256"] = values_checksum(self.values)
        with open(path, "wb") as fh:
            np.savez(fh, values=self.values, meta=np.array(json.dumps(meta)))

    @classmethod
    def load(cls, path, system: Optional[JointSystem] = None, query: Optional[Query] = None,
             expect: Optional[dict] = None) -> "Solution":
        """Load a saved solution; :class:`SolutionFileError` if the file is damaged or does not match.

        Checked: the file is a readable ``.npz`` with ``values`` and ``meta``; the stored configuration
        hash matches the stored configuration; ``values`` is a finite float array of shape
        ``(steps + 1, grid.states)`` matching its stored SHA-256 checksum (``meta["values_sha256"]``:
        values overwritten with the meta intact are refused); ``query`` (if given) describes the same
        question as the stored one; and every entry of ``expect`` equals the stored one (keys
        ``strategy``, ``dt``, ``tol``, ``mode``, or any key of the solution's ``config``, e.g.
        ``{"user": ..., "steps": 20}``), compared as canonical JSON; a mismatch names both. A swapped
        or damaged file never answers.
        """
        path_s = str(path)
        if Path(path_s).is_dir():
            raise SolutionFileError(f"solution file {path_s}: is a directory")
        if not Path(path_s).exists():
            raise SolutionFileError(f"solution file {path_s}: does not exist")
        if not Path(path_s).is_file():  # a FIFO or a device: reading it could block forever
            raise SolutionFileError(f"solution file {path_s}: is not a regular file")
        try:
            with np.load(path_s, allow_pickle=False) as data:
                if "meta" not in data.files or "values" not in data.files:
                    raise SolutionFileError(f"solution file {path_s}: damaged (lacks {'meta' if 'meta' not in data.files else 'values'})")
                meta = json.loads(str(data["meta"]))
                values = data["values"]
            grid = Grid.from_dict(meta["grid"])
            stored_hash = meta.get("config_hash")
            if stored_hash is None:
                raise SolutionFileError(f"solution file {path_s}: has no configuration hash (older format)")
            if solution_config_hash(meta) != stored_hash:
                raise SolutionFileError(f"solution file {path_s}: damaged (its configuration does not match its hash)")
            sol = cls(grid, values, float(meta["dt"]), meta["mode"], meta["strategy"], float(meta["tol"]),
                      SolveStats(**meta["stats"]), meta["config"], system, query)
        except SolutionFileError:
            raise
        except Exception as e:  # noqa: BLE001 - truncated, empty, not an npz, bad meta: all 'damaged'
            raise SolutionFileError(f"solution file {path_s}: damaged ({type(e).__name__}: {e})") from None
        steps = sol.config.get("steps")
        if (values.ndim != 2 or values.shape[0] < 1 or values.shape[1] != grid.states
                or (steps is not None and values.shape[0] != int(steps) + 1)):
            raise SolutionFileError(f"solution file {path_s}: values of shape {values.shape}, expected "
                                    f"({'steps' if steps is None else int(steps)} + 1, {grid.states})")
        if values.dtype.kind != "f" or not np.all(np.isfinite(values)):
            raise SolutionFileError(f"solution file {path_s}: values are not all finite numbers")
        if meta.get("values_sha256") is None:
            raise SolutionFileError(f"solution file {path_s}: has no checksum of its values (older format)")
        if values_checksum(values) != meta["values_sha256"]:
            raise SolutionFileError(f"solution file {path_s}: damaged (its values do not match their checksum)")
        wanted = dict(expect or {})
        if query is not None:
            wanted["query"] = query.describe()
        stored = {"strategy": sol.strategy, "dt": sol.dt, "tol": sol.tol, "mode": sol.mode, **sol.config}
        for k, v in wanted.items():
            if _canonical(stored.get(k)) != _canonical(v):
                diff = "; ".join(_differences(json.loads(_canonical(stored.get(k))), json.loads(_canonical(v)), k))
                raise SolutionFileError(f"solution file {path_s}: stored {k} does not match the requested one "
                                        f"({diff})")
        return sol


class SolutionFileError(ValueError):
    """A saved solution is damaged (truncated, empty, no meta, a directory in its place) or was computed
    for another configuration than the one requested."""


def sealed_meta(meta: dict, arrays: dict) -> dict:
    """``meta`` (JSON data) with ``config_hash`` (SHA-256 of everything but the timing stats) and
    ``array_sha256`` (one :func:`values_checksum` per array), for :func:`check_sealed`."""
    meta = json.loads(json.dumps(meta))
    meta["config_hash"] = hashlib.sha256(_canonical({k: v for k, v in meta.items() if k != "stats"}).encode()).hexdigest()
    meta["array_sha256"] = {k: values_checksum(v) for k, v in arrays.items()}
    return meta


def check_sealed(path_s: str, meta: dict, arrays: dict, query: Optional[Query] = None) -> None:
    """SolutionFileError unless ``meta`` (from :func:`sealed_meta`) matches its own hash, every array
    its checksum, and ``query`` (if given) the stored ``config["query"]``."""
    stored_hash, sums = meta.get("config_hash"), meta.get("array_sha256")
    if stored_hash is None or sums is None:
        raise SolutionFileError(f"solution file {path_s}: has no configuration hash or checksums (older format)")
    body = {k: v for k, v in meta.items() if k not in ("stats", "config_hash", "array_sha256")}
    if hashlib.sha256(_canonical(body).encode()).hexdigest() != stored_hash:
        raise SolutionFileError(f"solution file {path_s}: damaged (its configuration does not match its hash)")
    if set(sums) != set(arrays) or any(values_checksum(arrays[k]) != sums[k] for k in arrays):
        raise SolutionFileError(f"solution file {path_s}: damaged (its arrays do not match their checksums)")
    if query is not None:
        stored = meta.get("config", {}).get("query")
        if _canonical(stored) != _canonical(query.describe()):
            diff = "; ".join(_differences(json.loads(_canonical(stored)), json.loads(_canonical(query.describe())),
                                          "query"))
            raise SolutionFileError(f"solution file {path_s}: stored query does not match the requested one ({diff})")


def values_checksum(values: np.ndarray) -> str:
    """SHA-256 (hex) of a value array's dtype, shape and bytes (C order)."""
    v = np.ascontiguousarray(values)
    h = hashlib.sha256(f"{v.dtype.str}{v.shape}".encode())
    h.update(v.tobytes())
    return h.hexdigest()


def _differences(stored, wanted, path: str, limit: int = 4) -> list[str]:
    """Where two JSON values differ: ``"path: stored X, requested Y"`` for (at most ``limit``) leaves."""
    if isinstance(stored, dict) and isinstance(wanted, dict):
        out: list[str] = []
        for key in sorted(set(stored) | set(wanted), key=str):
            if _canonical(stored.get(key)) != _canonical(wanted.get(key)):
                out += _differences(stored.get(key), wanted.get(key), f"{path}.{key}", limit - len(out))
            if len(out) >= limit:
                break
        return out[:limit]
    return [f"{path}: stored {_short(stored, 80)}, requested {_short(wanted, 80)}"]


def _short(obj, n: int = 160) -> str:
    text = _canonical(obj)
    return text if len(text) <= n else text[: n - 3] + "..."


def _canonical(obj) -> str:
    return json.dumps(json.loads(json.dumps(obj)), sort_keys=True, separators=(",", ":"))


def solution_config_hash(meta: dict) -> str:
    """SHA-256 (hex) of what defines a saved solution: configuration (system, query, horizon, user
    config such as the goal, threshold and confidence), strategy, grid, dt, mode and tol."""
    key = {k: meta.get(k) for k in ("config", "strategy", "grid", "dt", "mode", "tol")}
    return hashlib.sha256(_canonical(key).encode()).hexdigest()


def _rows(z: np.ndarray, d: int, name: str) -> np.ndarray:
    z = np.atleast_2d(np.asarray(z, dtype=np.float64))
    if z.ndim != 2 or z.shape[1] != d:
        raise ValueError(f"{name} must have shape (N, {d}) or ({d},), got {np.shape(z)}")
    if not np.all(np.isfinite(z)):
        raise ValueError(f"{name} contains NaN or infinite entries")
    return z


def solve(system: JointSystem, grid: Grid, query: Query, steps: int, *, mode: str = "linear",
          out_of_grid: str = "clip", tol: float = 0.0, transitions: Optional[Transitions] = None,
          config: Optional[dict] = None) -> Solution:
    """Solve the recurrence for ``steps`` steps of ``system.dt`` seconds.

    mode: ``"linear"`` (multilinear interpolation) or ``"nearest"`` (snap next states to nodes).
    out_of_grid: a next physical state beyond a bounded axis is ``"clip"``-ped onto the boundary
      (default) or the control is ``"exclude"``-d at that node. Estimates are always clamped onto
      their axes. Both counts are in ``solution.stats``.
    tol: TTL counts ``V <= tol`` as reached.
    """
    _check_mode(mode)
    if int(steps) != steps or steps <= 0:
        raise ValueError(f"horizon steps must be a positive integer, got {steps}")
    if out_of_grid not in OUT_OF_GRID:
        raise ValueError(f"out_of_grid must be one of {OUT_OF_GRID}, got {out_of_grid!r}")
    if not np.isfinite(tol):
        raise ValueError("tol must be finite")
    t0 = time.perf_counter()
    tr = transitions if transitions is not None else build_transitions(system, grid, mode)
    X = grid.physical_grid_points()
    adm = np.ascontiguousarray(query.admissible(X, system), dtype=bool)
    excluded = 0
    if out_of_grid == "exclude":
        excluded = int((adm & tr.physical_outside).sum())
        adm = adm & ~tr.physical_outside
    l = np.asarray(query.target(_joint_points(grid), system), dtype=np.float64).astype(np.float32)
    t1 = time.perf_counter()
    values = np.empty((steps + 1, grid.states), dtype=np.float32)
    values[0] = l
    maximize = query.strategy == "max"
    for k in range(1, steps + 1):
        kernels.backup(values[k - 1], l, values[k], tr.pidx, tr.pw, tr.eidx, tr.ew, tr.eoff, adm, maximize)
    t2 = time.perf_counter()
    stats = SolveStats(solve_s=t2 - t1, precompute_s=t1 - t0,
                       backups=int(steps) * int(adm.sum()) * grid.n_estimate,
                       physical_out_of_grid=int((adm & tr.physical_outside).sum()) * grid.n_estimate
                       if out_of_grid == "clip" else 0,
                       estimate_out_of_grid=int(tr.estimate_outside), excluded_controls=excluded)
    cfg = {"system": system.describe(), "query": query.describe(), "steps": int(steps), "mode": mode,
           "out_of_grid": out_of_grid}
    if config:
        cfg["user"] = config
    return Solution(grid, values, float(system.dt), mode, query.strategy, float(tol), stats, cfg, system, query)


def _joint_points(grid: Grid) -> np.ndarray:
    """``grid.points()`` (the same values, C order) written in one pass instead of meshgrid + stack."""
    z = np.empty(grid.shape + (grid.ndim,))
    for k, a in enumerate(grid.axes):
        z[..., k] = a.nodes.reshape((1,) * k + (-1,) + (1,) * (grid.ndim - k - 1))
    return z.reshape(-1, grid.ndim)


def conservative_ttl(solutions: list[Solution], z0: np.ndarray) -> np.ndarray:
    """``max over theta*`` of the TTLs of per-hypothesis solutions (s); ``inf`` if any is unreached."""
    if not solutions:
        raise ValueError("conservative_ttl needs at least one solution")
    return np.max(np.stack([s.ttl(z0) for s in solutions]), axis=0)
