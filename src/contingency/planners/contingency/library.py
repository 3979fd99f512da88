"""A library of converged tree plans for fast cold plans (``ContingencyConfig.rti_cold = "library"``).

Built once per planner configuration from a grid of problems (each a planner and a
:class:`~contingency.planners.base.PlannerInput`: every entry is Ipopt's cold plan of that problem, kept
as controls: U0 and the branch blocks). A cold plan of the real-time iterations takes the entry nearest
in the normalised feature distance (:func:`plan_features`: robot position and speed, human position and
mean predicted speed, the branch cost weights, k_b; each feature divided by its spread over the library,
1 where it does not vary), rolls its controls out from the measured state and refines them by a few SQP
steps (:meth:`ContingencyPlanner._solve_library`). Build the grid away from the problems it will serve.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from contingency.road.bicycle import bicycle_step

__all__ = ["LibraryEntry", "PlanLibrary", "adapted_controls", "build_plan_library", "plan_features"]


def plan_features(x0: np.ndarray, kpreds: list[np.ndarray], w: np.ndarray, kb: int, dt: float) -> np.ndarray:
    """Features of a tree problem: robot x, y, speed; the first kept hypothesis's human x, y now and mean
    predicted speed over the first quarter of the horizon; the cost weights of the kept branches; k_b."""
    h = np.asarray(kpreds[0], float)
    j = max((len(h) - 1) // 4, 1)  # the first quarter of the horizon (paths may end at one place)
    hv = float(np.sum(np.hypot(np.diff(h[:j + 1, 0]), np.diff(h[:j + 1, 1])))) / (dt * j)
    return np.r_[x0[0], x0[1], x0[3], h[0, 0], h[0, 1], hv, np.asarray(w, float), float(kb)]


@dataclass(frozen=True)
class LibraryEntry:
    """One converged plan: its hypotheses, features, states, controls (U0 (2, N) and the NLP's branch
    blocks) and tree-NLP cost."""

    hyps: tuple[str, ...]
    features: np.ndarray
    Xs: tuple[np.ndarray, ...]  # states (4, N) per branch
    Us: tuple[np.ndarray, ...]  # full controls (2, N) per branch
    U0: np.ndarray
    Ds: tuple[np.ndarray, ...]
    cost: float


class PlanLibrary:
    """Entries of one configuration (``nlp_key``: :meth:`ContingencyConfig.nlp_key`) and their lookup."""

    def __init__(self, nlp_key: Any, entries: list[LibraryEntry], build_s: float = 0.0, failed: int = 0) -> None:
        self.nlp_key, self.entries, self.build_s, self.failed = nlp_key, list(entries), float(build_s), int(failed)
        self._groups: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray, list[LibraryEntry]]] = {}
        for hyps in dict.fromkeys(e.hyps for e in self.entries):
            es = [e for e in self.entries if e.hyps == hyps]
            F = np.stack([e.features for e in es])
            span = F.max(axis=0) - F.min(axis=0)
            self._groups[hyps] = (F, np.where(span > 1e-9, span, 1.0), es)

    def __len__(self) -> int:
        return len(self.entries)

    def nearest(self, hyps: tuple[str, ...], features: np.ndarray) -> LibraryEntry | None:
        """The entry over ``hyps`` nearest to ``features`` (squared distance, each feature over its spread;
        ties: the first built); None if no entry has these hypotheses."""
        near = self.nearest_k(hyps, features, 1)
        return near[0] if near else None

    def nearest_k(self, hyps: tuple[str, ...], features: np.ndarray, k: int) -> list[LibraryEntry]:
        """The (at most) ``k`` entries over ``hyps`` nearest to ``features``, nearest first (see :meth:`nearest`)."""
        group = self._groups.get(tuple(hyps))
        if group is None:
            return []
        F, scale, es = group
        if features.shape != F.shape[1:]:
            raise ValueError(f"features must have shape {F.shape[1:]}, got {features.shape}")
        d = np.sum(((F - features) / scale) ** 2, axis=1)
        return [es[i] for i in np.argsort(d, kind="stable")[:k]]


def adapted_controls(entry: LibraryEntry, x0: np.ndarray, cfg: Any) -> list[np.ndarray]:
    """Per branch, (2, N) controls that replay the entry's plan from ``x0``: its steering as planned, the
    acceleration that returns to its speed profile (clipped to the bounds); exactly its controls where
    ``x0`` has its start speed."""
    out = []
    for X, U in zip(entry.Xs, entry.Us):
        x, A = np.array(x0, float), np.empty_like(U)
        for k in range(U.shape[1]):
            A[0, k] = min(max((X[3, k] - x[3]) / cfg.dt, cfg.a_min), cfg.a_max)
            A[1, k] = U[1, k]
            x = np.array(bicycle_step(x, A[:, k], cfg.dt, cfg.substeps))
        out.append(A)
    return out


def build_plan_library(cases: Iterable[tuple[Any, Any]]) -> PlanLibrary:
    """The library of the problems ``cases`` = (ContingencyPlanner, PlannerInput) pairs, every planner of the
    same configuration (its NLP part, :meth:`ContingencyConfig.nlp_key`): Ipopt's cold plan of each (a
    problem whose start is in collision or whose plan fails is left out and counted in ``failed``);
    ``build_s`` the wall time. Deterministic: the same cases give the same entries, in their order."""
    t0, entries, failed, key = time.perf_counter(), [], 0, None
    for planner, inp in cases:
        k = planner.config.nlp_key()
        if key is not None and k != key:
            raise ValueError("build_plan_library: every case's planner must have the same configuration "
                             "(ContingencyConfig.nlp_key())")
        key = k
        planner.reset()
        x0, _, kb, preds = planner._setup(inp)
        if planner._start_in_collision(x0, preds):
            failed += 1
            continue
        hyps, nlp, w, kpreds, _, p = planner._tree_problem(inp, x0, kb, preds)
        ok, _, _, xopt, _ = planner._solve_ipopt(nlp, p, kb, planner._ipopt_start(nlp, x0, kpreds, None))
        if not ok:
            failed += 1
            continue
        Xs, U0, Ds, _ = nlp.unpack(xopt)
        Us = nlp.controls(U0, Ds, planner._shared_mask(kb)[1:])
        entries.append(LibraryEntry(hyps, plan_features(x0, kpreds, w, kb, planner.config.dt),
                                    tuple(np.array(X) for X in Xs), tuple(np.array(U) for U in Us), np.array(U0),
                                    tuple(np.array(D) for D in Ds), float(nlp.f_fun(xopt, p))))
        planner.reset()
    if key is None:
        raise ValueError("build_plan_library: cases must not be empty")
    return PlanLibrary(key, entries, time.perf_counter() - t0, failed)
