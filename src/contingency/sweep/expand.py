"""From a spec to its episodes (key, exact ``EpisodeConfig`` arguments, configuration hash), and every
check made before anything runs: registered names, episode fields, each episode's ``EpisodeConfig``."""
from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

from contingency.sweep.store import canonical_json, config_hash
from contingency.sweep.runners import DEFAULT_EPISODE_FN, EpisodeFn, import_modules, resolve_episode_fn
from contingency.sweep.spec import _RESERVED, NA_PRIOR, SweepSpec, spec_scenes
from contingency.multi.registry import available_multi_planners
from contingency.multi.scenes import MULTI_SCENES
from contingency.road.geometry import HYPOTHESES
from contingency.drivers.registry import available_drivers
from contingency.episode.config import EpisodeConfig
from contingency.planners import available_planners
from contingency.planners.registry import COMMIT_NEEDS_PLAN, returns_contingency_plan
from contingency.episode.setup import check_planner

__all__ = ["Episode", "prior_b_straight", "prior_belief", "expand", "validate_names", "check_sweep", "validate_episode_configs"]


# ------------------------------------------------------------------------------------ expansion
@dataclass(frozen=True)
class Episode:
    """One episode of a sweep: coordinates, EpisodeConfig keyword arguments and their hash."""

    key: dict[str, Any]
    params: dict[str, Any]
    config_hash: str


def prior_b_straight(goal: str, p_true: float) -> float:
    """b("straight") of a prior that puts ``p_true`` on the true goal ``goal``."""
    if goal not in HYPOTHESES:
        raise ValueError(f"goal must be one of {list(HYPOTHESES)}, got {goal!r}")
    return p_true if goal == "straight" else 1.0 - p_true


def prior_belief(goal: str, p_true: float | None, goals: tuple) -> list[float]:
    """Initial belief over ``goals`` with ``p_true`` on the true goal and the rest split equally
    (``p_true=None``: uniform), for scenes with more than two goals."""
    n = len(goals)
    if p_true is None:
        return [1.0 / n] * n
    return [p_true if g == goal else (1.0 - p_true) / (n - 1) for g in goals]


def several_humans(spec: SweepSpec) -> bool:
    """Whether the spec's episodes are of a several-human scene (``episode.scene`` or ``levels.scene``)."""
    return any(sc in MULTI_SCENES for sc in spec_scenes({"episode": spec.episode, "levels": spec.levels}))


def _human_beliefs(scene: str, goal: str, p_true: Any) -> list[list[float]]:
    """Several humans: each one's initial belief, ``p_true`` (one number, or one per human; None: uniform) on
    its true goal (``goal``: one per human, comma-separated) and the rest split equally."""
    humans = MULTI_SCENES[scene]
    goals = goal.split(",")
    ps = p_true if isinstance(p_true, list) else [p_true] * len(humans)
    return [prior_belief(g, p, h.goals) for g, p, h in zip(goals, ps, humans)]


def expand(spec: SweepSpec, salt: str = "") -> list[Episode]:
    """All episodes of ``spec`` in a fixed order (seed outermost, so any prefix covers every cell).

    Prior-independent planners (``spec.prior_independent``) run once per other coordinate with the
    uniform prior b = 0.5 and prior kind ``"n/a"``.
    """
    level_fields = list(spec.levels)
    level_combos = list(itertools.product(*(list(spec.levels[f].items()) for f in level_fields)))
    out: list[Episode] = []
    for seed in spec.seeds:
        for combo in level_combos:
            for goal in spec.goals:
                for planner in spec.planners:
                    kinds = [(NA_PRIOR, None)] if planner in spec.prior_independent else list(spec.priors.items())
                    for kind, p_true in kinds:
                        scene_goals = tuple(spec.episode.get("goals", HYPOTHESES))
                        scene = dict(zip(level_fields, (v for _n, v in combo))).get("scene",
                                                                                  spec.episode.get("scene"))
                        multi = scene in MULTI_SCENES
                        if multi:
                            beliefs = _human_beliefs(scene, goal, p_true)
                            b = beliefs[0][0]
                        elif len(scene_goals) > 2:
                            b = prior_belief(goal, p_true, scene_goals)[0]
                        else:
                            b = 0.5 if p_true is None else prior_b_straight(goal, p_true)
                        for driver in spec.drivers:
                            key: dict[str, Any] = {"planner": planner, "prior": kind, "goal": goal,
                                                   "driver": driver, "seed": seed}
                            params: dict[str, Any] = {"planner": planner, "goal": goal, "prior": b,
                                                      "driver": driver, "seed": seed}
                            for fname, (lname, value) in zip(level_fields, combo):
                                key[fname] = lname
                                params[fname] = value
                            params.update(spec.episode)
                            if multi:  # several humans: each one's full initial belief
                                params["priors"] = beliefs
                            elif len(scene_goals) > 2:  # three-way: the full initial belief
                                params["belief0"] = prior_belief(goal, p_true, scene_goals)
                            h = config_hash(params, salt=spec.salt + "|" + salt)
                            out.append(Episode(key=key, params=params, config_hash=h))
    if len({e.config_hash for e in out}) != len(out):
        raise ValueError(f"sweep {spec.name!r}: two episodes have identical parameters (duplicate levels?)")
    return out


# ----------------------------------------------------------------------------------- validation
def _registered_planners() -> set[str]:
    return set(available_planners())


def _registered_drivers() -> set[str]:
    return set(available_drivers())


def _episode_fields() -> set[str] | None:
    return {f.name for f in dataclasses.fields(EpisodeConfig)}


def validate_names(spec: SweepSpec, planners: Iterable[str] | None = None,
                   drivers: Iterable[str] | None = None, fields: Iterable[str] | None = None) -> None:
    """Raise ValueError if the spec names a planner, driver or episode field not in the given sets.

    A set left as ``None`` is not checked.
    """
    checks = [("planner", spec.planners, planners), ("driver", spec.drivers, drivers)]
    for what, names, known in checks:
        if known is None:
            continue
        known = set(known)
        bad = [n for n in names if n not in known]
        if bad:
            raise ValueError(f"sweep {spec.name!r}: unknown {what}(s) {bad}; registered: {sorted(known)}")
    if fields is not None:
        fields = set(fields)
        used = set(_RESERVED) | set(spec.levels) | set(spec.episode)
        bad = sorted(used - fields)
        if bad:
            raise ValueError(f"sweep {spec.name!r}: {bad} are not EpisodeConfig fields; fields: {sorted(fields)}")


def check_sweep(spec: SweepSpec, *, episode_fn: EpisodeFn | str | None = None,
                known_planners: Iterable[str] | None = None, known_drivers: Iterable[str] | None = None,
                known_fields: Iterable[str] | None = None) -> list[Episode]:
    """Everything ``run_sweep`` checks before it runs anything, without a store: plug-in imports, the
    episode function, names (against the registries with the default episode function, else against
    ``known_*`` if given) and, with the default episode function, every episode's ``EpisodeConfig``.
    Returns the expanded episodes; ValueError on the first problem."""
    import_modules(spec.imports)
    _fn, identity = resolve_episode_fn(episode_fn)
    if identity == DEFAULT_EPISODE_FN and several_humans(spec):  # drivers: one per human, each checked by the
        validate_names(spec, available_multi_planners() if known_planners is None else known_planners, None)  # EpisodeConfigs
        known_fields = _episode_fields() if known_fields is None else known_fields
    elif identity == DEFAULT_EPISODE_FN:
        validate_names(spec, _registered_planners() if known_planners is None else known_planners,
                       _registered_drivers() if known_drivers is None else known_drivers)
        known_fields = _episode_fields() if known_fields is None else known_fields
    validate_names(spec, known_planners, known_drivers, known_fields)
    episodes = expand(spec, salt=identity)
    if identity == DEFAULT_EPISODE_FN:
        validate_episode_configs(spec, episodes)
    return episodes


def validate_episode_configs(spec: SweepSpec, episodes: Sequence[Episode]) -> None:
    """Build every episode's ``EpisodeConfig`` before anything runs; the first invalid one is a
    ValueError naming the sweep, the episode key and the field (and how many episodes share it)."""
    errors: dict[str, list[Episode]] = {}
    planners_seen: set[str] = set()
    for ep in episodes:
        try:
            cfg = EpisodeConfig(**ep.params)
            once = canonical_json([cfg.planner, dict(cfg.planner_options), list(cfg.goals), cfg.scene])
            if once not in planners_seen:  # options and factory checked once per distinct planner set-up
                planners_seen.add(once)
                check_planner(cfg)
        except (TypeError, ValueError) as e:
            errors.setdefault(str(e), []).append(ep)
            continue
        if (cfg.execution == "commit" and cfg.scene != "paper" and cfg.planner in available_planners()
                and returns_contingency_plan(cfg.planner) is False):
            errors.setdefault(COMMIT_NEEDS_PLAN.format(name=cfg.planner)
                              + " (in a sweep: --set 'episode.execution=\"receding\"')", []).append(ep)
    if errors:
        msg, eps = next(iter(errors.items()))
        more = f" ({len(eps)} of {len(episodes)} episodes)" if len(eps) > 1 else ""
        others = f"; and {len(errors) - 1} other problem(s)" if len(errors) > 1 else ""
        raise ValueError(f"sweep {spec.name!r}: episode {canonical_json(eps[0].key)}: {msg}{more}{others}; "
                         f"nothing was run")
