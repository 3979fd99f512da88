"""The episode configuration (:class:`EpisodeConfig`): one validated, frozen, JSON-able record of
everything an episode depends on. Speeds in m/s, times in s, poses (x m, y m, heading rad) in
highway-env's intersection frame."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Mapping

import numpy as np

from contingency.drivers.registry import available_drivers
from contingency.human.model import DEFAULT_CONFIDENCE, DEFAULT_THRESHOLD
from contingency.multi.registry import available_multi_planners, multi_returns_contingency_plan
from contingency.multi.scenes import MULTI_SCENES
from contingency.road.geometry import HYPOTHESES, HYPOTHESES_3WAY

__all__ = ["EpisodeConfig", "EXECUTIONS", "TTL_PLANNERS", "SCENE_NAMES", "ADMISSIBLE", "PREDICTIONS"]

EXECUTIONS = ("receding", "commit")
SCENE_NAMES = ("highway", "paper", *MULTI_SCENES)
"""The scenes (:data:`contingency.episode.scenes.SCENES` runs each by name); those of several humans are
:data:`contingency.multi.scenes.MULTI_SCENES`."""
ADMISSIBLE = ("state", "node")
"""Where ``U^t`` evaluates ``P(u | x; g*)``: at the human's exact state, or at the nearest Q-grid node."""
PREDICTIONS = ("path", "set")
"""What the contingency planners keep clear of: one predicted path per hypothesis ("path", the paper's), or
the occupancy cover of every likely human of each hypothesis ("set", :mod:`contingency.human.occupancy`)."""
TTL_PLANNERS = ("max-ttl", "adaptive-ttl")
"""Planners whose branch time is the worst-case TTL (``branch_time_used_s``, ``guarantee_held``)."""


def _check_range(name: str, value: float, lo: float, hi: float, open_lo: bool = False) -> float:
    br = "(" if open_lo else "["
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number in {br}{lo}, {hi}], got {value!r}")
    v = float(value)
    ok = np.isfinite(v) and (v > lo if open_lo else v >= lo) and v <= hi
    if not ok:
        raise ValueError(f"{name} must be in {br}{lo}, {hi}], got {value!r}")
    return v


def _is_int(value: Any) -> bool:
    """An integer that is not a bool (floats with an integer value are accepted, as before)."""
    if isinstance(value, (bool, np.bool_)):
        return False
    if isinstance(value, (int, np.integer)):
        return True
    return isinstance(value, (float, np.floating)) and math.isfinite(value) and float(value).is_integer()


def _human_priors(priors: Any, humans: tuple) -> tuple:
    """``priors`` of a several-human scene checked: per human b("straight") in (0, 1) (the rest split equally)
    or its full belief over its goals (entries in (0, 1) summing to 1 within 1e-6)."""
    what = (f"priors must be {len(humans)} entries, each b('straight') in the open interval (0, 1) or the "
            f"human's full belief over its goals, got {priors!r}")
    if isinstance(priors, (str, bytes)) or not hasattr(priors, "__len__") or len(priors) != len(humans):
        raise ValueError(what)
    out = []
    for p, h in zip(priors, humans):
        if isinstance(p, (bool, np.bool_)):
            raise ValueError(what)
        if isinstance(p, (int, float, np.number)):
            if not 0.0 < float(p) < 1.0:
                raise ValueError(what)
            out.append(float(p))
            continue
        try:
            b = np.asarray(p, dtype=float).ravel()
        except (TypeError, ValueError):
            raise ValueError(what) from None
        if b.shape != (len(h.goals),) or not np.all(np.isfinite(b) & (b > 0) & (b < 1)) or abs(b.sum() - 1) > 1e-6:
            raise ValueError(what)
        out.append(tuple(float(v) for v in b / b.sum()))
    return tuple(out)


@dataclass(frozen=True)
class EpisodeConfig:
    """One episode. Speeds in m/s, times in s; ``prior`` = b("straight") at t = 0 (open interval (0, 1)).

    ``goal``: the human's true goal. ``human_speed=None``: the model preset's speed.
    ``confidence``: belief level in the true goal whose first crossing is recorded; with ``threshold``
    (the legal set ``U^t = {u : P(u | x, g*) >= threshold}``) it also configures the TTL oracle.
    ``planner_options``: keyword arguments for ``make_planner`` (stored sorted, as pairs).
    ``n_substeps``: simulator frames per model step; None = chosen so that the planner's Euler frames
    are whole numbers of simulator frames (see ``timing``).
    ``human_start``: (x, y, phi) of the human; None = the model's start (``model.config.start``).
    ``robot_start``: (x, y, heading) of the robot; None = ``WorldConfig``'s default (see
    :data:`contingency.sim.world.DEFAULT_ROBOT_START`).
    ``execution``: "receding" (replan every control period, the default) or "commit" (plan once at
    t = 0, execute the shared segment, take the argmax-belief branch at the branch time, open loop);
    see the module docstring.
    ``admissible``: the analysis' admissible set ``U^t = {u : P(u | x; g*) >= threshold}`` (branch times,
    the ``adversarial`` and ``worst-case`` drivers): "state" (``P`` at the human's exact state, the
    likelihood the robot's learner uses), "node" (at the nearest Q-grid node, with the exact
    search up to 200,000 frontier states before the oracle's bound: the earlier analysis) or None (the
    model preset's ``controls_at``). ``inside_ut_share`` and ``guarantee_held`` always test the human
    against the exact-state set (the human the robot observes).
    ``prediction``: "path" (default: the planners keep clear of one predicted pose sequence per hypothesis)
    or "set" (of the occupancy cover of every human whose every action lies in ``U^t``: the humans the
    branch time is certified for; built-in contingency planners, highway scene).
    ``scene``: "highway" (default, this module) or "paper" (the reference's Table I scene and protocol,
    :mod:`contingency.paper.protocol`; speeds are the cars' initial speeds there).
    """

    planner: str = "max-ttl"
    goal: str = "straight"
    prior: float = 0.5
    driver: str = "noisily-rational"
    seed: int = 0
    robot_speed: float = 6.0
    human_speed: float | None = None
    duration_s: float = 8.0
    confidence: float = DEFAULT_CONFIDENCE
    threshold: float = DEFAULT_THRESHOLD
    n_substeps: int | None = None
    background_cars: int = 0
    stop_at_goal: bool = True
    human_start: tuple | None = None
    robot_start: tuple | None = None
    planner_options: tuple = ()
    execution: str = "receding"
    scene: str = "highway"
    goals: tuple = HYPOTHESES  # the hypotheses: HYPOTHESES, or HYPOTHESES_3WAY (reach preset "highway-3way")
    belief0: tuple | None = None  # initial belief over ``goals``; None: (prior, 1 - prior), or for three
    #                               goals b(straight) = prior and the rest split equally
    admissible: str | None = None  # "state" | "node" | None (the preset's): see the class docstring
    prediction: str = "path"  # "path" | "set": see the class docstring
    priors: tuple | None = None  # several humans: per human b("straight") at t = 0 (the rest split equally) or
    #                              its full belief over its goals; None: ``prior`` for every one

    @property
    def n_humans(self) -> int:
        """Humans in the scene (1 unless a several-human scene)."""
        return len(MULTI_SCENES[self.scene]) if self.scene in MULTI_SCENES else 1

    def human_list(self, field_name: str) -> tuple:
        """Several humans: ``goal`` / ``driver`` split at commas, one per human (one value: every human's)."""
        parts = tuple(p.strip() for p in str(getattr(self, field_name)).split(","))
        return parts * self.n_humans if len(parts) == 1 else parts

    def _check_multi(self) -> None:
        """A several-human scene: per-human goals, drivers and priors."""
        humans = MULTI_SCENES[self.scene]
        if self.planner not in available_multi_planners():
            raise ValueError(f"scene {self.scene!r}: planner must be one of {', '.join(available_multi_planners())} "
                             f"(or a plug-in's: register_multi_planner), got {self.planner!r}")
        if self.execution == "commit" and multi_returns_contingency_plan(self.planner) is False:
            raise ValueError(f"planner {self.planner!r} returns no contingency plan; commit execution needs one: "
                             "use --execution receding")
        if self.goals != HYPOTHESES or self.belief0 is not None:
            raise ValueError(f"scene {self.scene!r}: each human's goals are its approach's; goals and belief0 are "
                             "for one human (give priors)")
        if self.admissible not in (None, "state"):
            raise ValueError(f"scene {self.scene!r} analyses U^t at the exact state (admissible None or 'state')")
        if self.human_start is not None:
            raise ValueError(f"scene {self.scene!r} places its humans itself (human_start is for one human)")
        for name in ("goal", "driver"):
            vals = self.human_list(name)
            if len(vals) != len(humans):
                raise ValueError(f"{name} must be one value or {len(humans)} comma-separated ones (one per human of "
                                 f"{self.scene!r}), got {getattr(self, name)!r}")
        for i, (g, h) in enumerate(zip(self.human_list("goal"), humans)):
            if g not in h.goals:
                raise ValueError(f"goal of human {i} must be one of {h.goals}, got {g!r}")
        for d in self.human_list("driver"):
            if d not in available_drivers():
                raise ValueError(f"unknown driver {d!r}; valid drivers: {', '.join(available_drivers())}")
        if self.priors is not None:
            object.__setattr__(self, "priors", _human_priors(self.priors, humans))

    def initial_beliefs(self) -> tuple:
        """Several humans: each one's belief over its goals at t = 0 (its ``priors`` entry: a full belief, or
        b("straight") with the rest split equally)."""
        humans = MULTI_SCENES[self.scene]
        pri = self.priors if self.priors is not None else (self.prior,) * len(humans)
        return tuple(np.array(p, dtype=float) if isinstance(p, tuple) else
                     np.array([p] + [(1.0 - p) / (len(h.goals) - 1)] * (len(h.goals) - 1)) for p, h in zip(pri, humans))

    def __post_init__(self) -> None:
        if self.prediction not in PREDICTIONS:
            raise ValueError(f"prediction must be one of {PREDICTIONS}, got {self.prediction!r}")
        if self.prediction == "set" and self.scene == "paper":  # (several humans: either prediction)
            raise ValueError("prediction='set' is for the highway scene (the paper scene plans against its splines)")
        if self.scene not in SCENE_NAMES:
            raise ValueError(f"scene must be one of {SCENE_NAMES}, got {self.scene!r}")
        if self.admissible is not None and self.admissible not in ADMISSIBLE:
            raise ValueError(f"admissible must be one of {ADMISSIBLE} or None (the preset's), got {self.admissible!r}")
        if self.admissible is not None and self.scene == "paper":
            raise ValueError("admissible is for the highway scene (the paper scene's reference model snaps to nodes)")
        if self.execution not in EXECUTIONS:
            raise ValueError(f"execution must be one of {EXECUTIONS}, got {self.execution!r}")
        if not isinstance(self.planner, str) or not self.planner:
            raise ValueError(f"planner must be a non-empty name, got {self.planner!r}")
        goals = (self.goals,) if isinstance(self.goals, str) else tuple(str(g) for g in self.goals)
        if goals not in (HYPOTHESES, HYPOTHESES_3WAY):
            raise ValueError(f"goals must be {list(HYPOTHESES)} or {list(HYPOTHESES_3WAY)}, got {list(goals)!r}")
        object.__setattr__(self, "goals", goals)
        multi = self.scene in MULTI_SCENES
        if multi:
            self._check_multi()
        elif self.priors is not None:
            raise ValueError(f"priors is for the scenes of several humans ({', '.join(MULTI_SCENES)}); give prior")
        if not multi and self.goal not in goals:
            raise ValueError(f"goal must be one of {goals}, got {self.goal!r}")
        if self.belief0 is not None:
            try:
                b0 = np.asarray(self.belief0, dtype=float).ravel()
            except (TypeError, ValueError):
                raise ValueError(f"belief0 must be {len(goals)} probabilities in (0, 1) summing to 1, "
                                 f"got {self.belief0!r}") from None
            if b0.shape != (len(goals),) or not np.all(np.isfinite(b0) & (b0 > 0) & (b0 < 1)) \
                    or abs(b0.sum() - 1.0) > 1e-6:
                raise ValueError(f"belief0 must be {len(goals)} probabilities in (0, 1) summing to 1, "
                                 f"got {self.belief0!r}")
            object.__setattr__(self, "belief0", tuple(float(v) for v in b0 / b0.sum()))
            object.__setattr__(self, "prior", float(b0[0] / b0.sum()))
        if (isinstance(self.prior, (bool, np.bool_)) or not isinstance(self.prior, (int, float, np.number))
                or not 0.0 < float(self.prior) < 1.0):
            raise ValueError(f"prior must lie in the open interval (0, 1), got {self.prior!r}")
        object.__setattr__(self, "prior", float(self.prior))
        if not multi and self.driver not in available_drivers():
            raise ValueError(f"unknown driver {self.driver!r}; valid drivers: {', '.join(available_drivers())}")
        if not _is_int(self.seed) or not 0 <= self.seed < 2**63:
            raise ValueError(f"seed must be an integer in [0, 2**63), got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "robot_speed", _check_range("robot_speed", self.robot_speed, 0.0, 20.0))
        if self.human_speed is not None:
            object.__setattr__(self, "human_speed", _check_range("human_speed", self.human_speed, 0.0, 20.0, True))
        object.__setattr__(self, "duration_s", _check_range("duration_s", self.duration_s, 0.0, 120.0, True))
        object.__setattr__(self, "confidence", _check_range("confidence", self.confidence, 0.5, 1.0, True))
        if not self.confidence < 1.0:
            raise ValueError(f"confidence must be in (0.5, 1), got {self.confidence!r}")
        object.__setattr__(self, "threshold", _check_range("threshold", self.threshold, 0.0, 1.0))
        if self.n_substeps is not None and (not _is_int(self.n_substeps) or not 1 <= self.n_substeps <= 100):
            raise ValueError(f"n_substeps must be None (auto) or an integer in [1, 100], got {self.n_substeps!r}")
        if not _is_int(self.background_cars) or not 0 <= self.background_cars <= 20:
            raise ValueError(f"background_cars must be an integer in [0, 20], got {self.background_cars!r}")
        if not isinstance(self.stop_at_goal, (bool, np.bool_)):
            raise ValueError(f"stop_at_goal must be true or false, got {self.stop_at_goal!r}")
        object.__setattr__(self, "stop_at_goal", bool(self.stop_at_goal))
        for name in ("human_start", "robot_start"):
            pose = getattr(self, name)
            if pose is not None:
                try:
                    arr = np.asarray(pose, dtype=float)
                except (TypeError, ValueError):
                    arr = np.full(0, np.nan)
                if arr.shape != (3,) or not np.all(np.isfinite(arr)):
                    raise ValueError(f"{name} must be None or a finite (x m, y m, heading rad), got {pose!r}")
                object.__setattr__(self, name, tuple(float(v) for v in arr))
        opts = self.planner_options
        if isinstance(opts, Mapping):
            opts = tuple(sorted(opts.items()))
        try:
            opts = tuple((str(k), v) for k, v in opts)
        except (TypeError, ValueError):
            raise ValueError("planner_options must be a mapping or (name, value) pairs") from None
        object.__setattr__(self, "planner_options", opts)

    def to_dict(self) -> dict:
        """JSON-able dict of the configuration (``planner_options`` as a dict)."""
        d = asdict(self)
        d["planner_options"] = dict(self.planner_options)
        if self.goals == HYPOTHESES and self.belief0 is None:  # two-goal records stay as they were
            d.pop("goals")
            d.pop("belief0")
        if self.admissible is None:  # records of the preset's set stay as they were
            d.pop("admissible")
        if self.prediction == "path":  # path-prediction records stay as they were
            d.pop("prediction")
        if self.priors is None:  # so do the records of one human
            d.pop("priors")
        return d

    def initial_belief(self) -> np.ndarray:
        """The belief over ``goals`` at t = 0 (see ``belief0``)."""
        if self.belief0 is not None:
            return np.array(self.belief0)
        if len(self.goals) == 2:
            return np.array([self.prior, 1.0 - self.prior])
        rest = (1.0 - self.prior) / (len(self.goals) - 1)
        return np.array([self.prior] + [rest] * (len(self.goals) - 1))
