"""Tensor-product grids over the joint state z = [x_H, estimate].

A :class:`Grid` is a product of uniform :class:`Axis` objects. The first ``state_dim`` axes hold the
human's physical state, the remaining ones the learner's estimate. Values live on the nodes in C
order, so that all estimate nodes of one physical cell are contiguous (the solver relies on this).

Interpolation between nodes is either ``"linear"`` (multilinear, the default) or ``"nearest"``
(snap to the nearest node, as the reference MATLAB code does; halves round away from zero).
Coordinates outside a bounded axis are clamped onto it and reported as out of grid; periodic axes
wrap.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

MODES = ("linear", "nearest")
MAX_GRID_NODES = 500_000_000
"""Largest grid (joint nodes) built: ~4x the ``highway-3way`` preset's 127.7 M; one float32 value layer
of it is 2 GB. A larger grid is refused when it is declared, before anything is allocated."""


def _check_mode(mode: str) -> str:
    if mode not in MODES:
        raise ValueError(f"interpolation mode must be one of {MODES}, got {mode!r}")
    return mode


@dataclass(frozen=True)
class Axis:
    """One uniform axis.

    Bounded: ``n`` nodes from ``lo`` to ``hi`` inclusive. Periodic: ``n`` nodes ``lo + i (hi-lo)/n``,
    ``hi`` identified with ``lo`` (e.g. a heading in ``[0, 2 pi)``).
    """

    lo: float
    hi: float
    n: int
    periodic: bool = False
    name: str = ""

    def __post_init__(self) -> None:
        label = self.name or "axis"
        if not (np.isfinite(self.lo) and np.isfinite(self.hi)):
            raise ValueError(f"{label}: bounds must be finite, got lo={self.lo}, hi={self.hi}")
        if not self.hi > self.lo:
            raise ValueError(f"{label}: empty or inverted axis, need hi > lo, got lo={self.lo}, hi={self.hi}")
        if int(self.n) != self.n or self.n < (1 if self.periodic else 2):
            raise ValueError(f"{label}: n must be an integer >= {1 if self.periodic else 2}, got {self.n}")
        object.__setattr__(self, "n", int(self.n))
        object.__setattr__(self, "lo", float(self.lo))
        object.__setattr__(self, "hi", float(self.hi))

    @property
    def spacing(self) -> float:
        return (self.hi - self.lo) / (self.n if self.periodic else self.n - 1)

    @property
    def nodes(self) -> np.ndarray:
        return self.lo + self.spacing * np.arange(self.n)

    def stencil(self, q: np.ndarray, mode: str = "linear") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-coordinate interpolation stencil.

        Returns ``(i0, i1, w, outside)``: the value at ``q`` is ``(1-w) v[i0] + w v[i1]``; ``outside``
        flags coordinates beyond a bounded axis (they were clamped). Nearest mode gives ``w = 0``.
        """
        q = np.asarray(q, dtype=np.float64)
        t = (q - self.lo) / self.spacing
        if self.periodic:
            outside = np.zeros(q.shape, dtype=bool)
            t = np.mod(t, self.n)
            if mode == "nearest":
                i0 = np.floor(t + 0.5).astype(np.int64) % self.n
                return i0, i0, np.zeros_like(t), outside
            f = np.floor(t)
            i0 = f.astype(np.int64) % self.n
            return i0, (i0 + 1) % self.n, t - f, outside
        tol = 1e-9
        outside = (t < -tol) | (t > self.n - 1 + tol)
        t = np.clip(t, 0.0, self.n - 1)
        if mode == "nearest":
            i0 = np.minimum(np.floor(t + 0.5).astype(np.int64), self.n - 1)
            return i0, i0, np.zeros_like(t), outside
        i0 = np.minimum(np.floor(t).astype(np.int64), self.n - 2)
        return i0, i0 + 1, t - i0, outside

    def to_dict(self) -> dict:
        return {"lo": self.lo, "hi": self.hi, "n": self.n, "periodic": self.periodic, "name": self.name}


def check_grid_size(shape: Sequence[int], what: str = "grid") -> int:
    """The node count of a grid of ``shape``; ValueError with the estimate above :data:`MAX_GRID_NODES`."""
    import math

    n = math.prod(int(k) for k in shape)
    if n > MAX_GRID_NODES:
        raise ValueError(f"{what} of shape {tuple(int(k) for k in shape)} has {n:,} nodes ({4 * n / 1e9:,.1f} GB per "
                         f"float32 value layer), more than the limit of {MAX_GRID_NODES:,} (reach.grid.MAX_GRID_NODES)")
    return n


@dataclass(frozen=True)
class Grid:
    """Product grid; ``axes[:state_dim]`` physical, the rest the learner's estimate."""

    axes: tuple[Axis, ...]
    state_dim: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "axes", tuple(self.axes))
        if not all(isinstance(a, Axis) for a in self.axes):
            raise ValueError("grid.axes must all be reach.Axis objects")
        if not 1 <= self.state_dim < len(self.axes):
            raise ValueError(
                f"grid.state_dim must be in [1, {len(self.axes) - 1}] (at least one estimate axis), got {self.state_dim}"
            )
        check_grid_size([a.n for a in self.axes], "grid")

    @classmethod
    def from_axes(cls, state_axes: Sequence[Axis], estimate_axes: Sequence[Axis]) -> "Grid":
        return cls(tuple(state_axes) + tuple(estimate_axes), len(state_axes))

    # ---- shapes -----------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(a.n for a in self.axes)

    @property
    def ndim(self) -> int:
        return len(self.axes)

    @property
    def estimate_dim(self) -> int:
        return self.ndim - self.state_dim

    @property
    def state_axes(self) -> tuple[Axis, ...]:
        return self.axes[: self.state_dim]

    @property
    def estimate_axes(self) -> tuple[Axis, ...]:
        return self.axes[self.state_dim :]

    @property
    def states(self) -> int:
        return int(np.prod(self.shape))

    @property
    def n_physical(self) -> int:
        return int(np.prod(self.shape[: self.state_dim]))

    @property
    def n_estimate(self) -> int:
        return int(np.prod(self.shape[self.state_dim :]))

    def physical_grid_points(self) -> np.ndarray:
        """All physical nodes, shape ``(n_physical, state_dim)``, C order."""
        return _mesh(self.state_axes)

    def estimate_grid_points(self) -> np.ndarray:
        """All estimate nodes, shape ``(n_estimate, estimate_dim)``, C order."""
        return _mesh(self.estimate_axes)

    def points(self) -> np.ndarray:
        """All joint nodes, shape ``(states, ndim)``, C order."""
        return _mesh(self.axes)

    # ---- interpolation ------------------------------------------------------------------------
    def stencil(self, points: np.ndarray, mode: str = "linear", axes: slice | None = None):
        """Flat node indices and weights interpolating at ``points``.

        ``axes`` selects a sub-grid (e.g. ``slice(0, state_dim)``); indices are flat in that sub-grid.
        Returns ``(idx (N, C), w (N, C), outside (N,))`` with ``C = 2**d`` (linear) or 1 (nearest).
        """
        _check_mode(mode)
        sub = self.axes if axes is None else self.axes[axes]
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != len(sub):
            raise ValueError(f"points must have shape (N, {len(sub)}), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("points contain NaN or infinite coordinates")
        return _stencil(sub, pts, mode)

    def interpolate(self, values: np.ndarray, points: np.ndarray, mode: str = "linear") -> np.ndarray:
        """Interpolate node values (last axis = flat node index) at ``points`` (N, ndim)."""
        idx, w, _ = self.stencil(points, mode)
        v = np.asarray(values)
        return np.sum(v[..., idx] * w, axis=-1)

    def nearest_index(self, points: np.ndarray) -> np.ndarray:
        idx, _, _ = self.stencil(points, "nearest")
        return idx[:, 0]

    def to_dict(self) -> dict:
        return {"axes": [a.to_dict() for a in self.axes], "state_dim": self.state_dim}

    @classmethod
    def from_dict(cls, d: dict) -> "Grid":
        return cls(tuple(Axis(**a) for a in d["axes"]), int(d["state_dim"]))


def stencil(axes: Sequence[Axis], points: np.ndarray, mode: str = "linear"):
    """Interpolation stencil of ``points`` (N, len(axes)) on the product of ``axes`` (any axes,
    e.g. a physical grid alone). Returns ``(idx (N, C), w (N, C), outside (N,))``."""
    _check_mode(mode)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != len(axes):
        raise ValueError(f"points must have shape (N, {len(axes)}), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points contain NaN or infinite coordinates")
    return _stencil(tuple(axes), pts, mode)


def mesh(axes: Sequence[Axis]) -> np.ndarray:
    """All nodes of the product of ``axes``, shape ``(prod n, len(axes))``, C order."""
    return _mesh(axes)


def _mesh(axes: Sequence[Axis]) -> np.ndarray:
    mesh = np.meshgrid(*[a.nodes for a in axes], indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def _stencil(axes: Sequence[Axis], pts: np.ndarray, mode: str):
    n = pts.shape[0]
    shape = [a.n for a in axes]
    strides = np.array([int(np.prod(shape[k + 1 :])) for k in range(len(shape))], dtype=np.int64)
    per_axis = [a.stencil(pts[:, k], mode) for k, a in enumerate(axes)]
    outside = np.zeros(n, dtype=bool)
    for _, _, _, o in per_axis:
        outside |= o
    if mode == "nearest":
        idx = np.zeros(n, dtype=np.int64)
        for k, (i0, _, _, _) in enumerate(per_axis):
            idx += i0 * strides[k]
        return idx[:, None], np.ones((n, 1)), outside
    d = len(axes)
    corners = 1 << d
    idx = np.zeros((n, corners), dtype=np.int64)
    w = np.ones((n, corners))
    for c in range(corners):
        for k, (i0, i1, wk, _) in enumerate(per_axis):
            if (c >> (d - 1 - k)) & 1:
                idx[:, c] += i1 * strides[k]
                w[:, c] *= wk
            else:
                idx[:, c] += i0 * strides[k]
                w[:, c] *= 1.0 - wk
    return idx, w, outside
