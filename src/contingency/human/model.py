"""The one boundary between ``contingency`` and ``reach``'s human model.

Everything the driving side needs of the human model is written down in :class:`HumanModel` (a typed
Protocol that ``reach.scenarios.intersection.IntersectionModel`` satisfies, as do the tests'
stand-ins); the optional parts (a start pose, goal regions) are read through :func:`start_pose` and
:func:`in_goal`, never by ad-hoc ``getattr`` probes elsewhere. :func:`load_human_model` is the one
per-process cache of models (``reach`` caches their Q tables and value functions on disk).
Frame: highway-env's intersection frame (x right, y down); m, s, rad.
"""
from __future__ import annotations

from typing import Any, Optional, Protocol, Sequence, runtime_checkable

import numpy as np
from reach.scenarios.intersection import build_model
from reach.scenarios.intersection import build_model, preset_config

__all__ = ["HumanModel", "load_human_model", "start_pose", "in_goal", "DEFAULT_THRESHOLD", "DEFAULT_CONFIDENCE"]

DEFAULT_THRESHOLD = 0.27
"""delta: the legal set ``U^t = {u : P(u | x, g_true) >= delta}`` (the paper's 0.27); every default uses it."""
DEFAULT_CONFIDENCE = 0.9
"""The belief on the true goal that counts as learnt (the TTL target); every default uses it."""


@runtime_checkable
class HumanModel(Protocol):
    """The analysed human: a Dubins car with a Boltzmann likelihood per goal and the robot's learner.

    ``step(x (N, 3), u (N,)) -> (N, 3)``; ``likelihood(x (N, 3)) -> (N, n_controls, K)``;
    ``learner``: a ``reach`` learner (``from_belief``, ``to_belief``, ``update``).
    """

    dt: float
    speed: float
    turn_rates: np.ndarray
    goal_names: Sequence[str]
    learner: Any

    def step(self, x: np.ndarray, u) -> np.ndarray: ...

    def likelihood(self, x: np.ndarray) -> np.ndarray: ...


_MODELS: dict = {}


def load_human_model(human_speed: Optional[float] = None, preset: str = "highway",
                     controls_at: Optional[str] = None) -> HumanModel:
    """The ``reach`` intersection model for ``preset`` (cached per process; speed in m/s, None = preset's).

    ``controls_at``: where its ``U^t`` evaluates the likelihood, "state" or "node" (None: the preset's)."""

    if controls_at is not None and controls_at == preset_config(preset).controls_at:
        controls_at = None  # the preset's own: one model
    key = (preset, None if human_speed is None else float(human_speed))
    if controls_at is not None:
        key = (*key, controls_at)
    if key not in _MODELS:
        kw: dict = {} if human_speed is None else {"human_speed": float(human_speed)}
        if controls_at is not None:
            kw["controls_at"] = controls_at
        _MODELS[key] = build_model(preset=preset, **kw)
    return _MODELS[key]


def start_pose(model: Any) -> Optional[tuple[float, float, float]]:
    """The model's human start (x m, y m, phi rad): ``model.human_start`` or reach's ``model.config.start``;
    None if the model has none."""
    start = getattr(model, "human_start", None)
    if start is None:
        start = getattr(getattr(model, "config", None), "start", None)
    return None if start is None else tuple(float(v) for v in np.asarray(start, dtype=float))


def in_goal(model: Any, x_h: np.ndarray, goal_index: int) -> bool:
    """Whether the human state (3,) lies in the model's region of goal ``goal_index`` (``model.in_goal`` or
    reach's ``model.human.in_goal``; False if the model has no goal regions): past it the analysed model
    has ended, the human keeps its lane and the belief is no longer updated."""
    fn = getattr(model, "in_goal", None) or getattr(getattr(model, "human", None), "in_goal", None)
    if fn is None:
        return False
    return bool(np.asarray(fn(np.asarray(x_h, dtype=float)[None], goal_index)).ravel()[0])
