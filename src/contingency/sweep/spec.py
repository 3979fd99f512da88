"""The sweep spec: a validated declaration of a sweep's axes (TOML file + ``--set`` overrides).

See ``experiments/driving_table.toml`` (``contingency/configs/driving_table.toml``) for the format.
"""
from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from contingency.configs import config_path
from contingency.multi.scenes import MULTI_SCENES
from contingency.road.geometry import HYPOTHESES, HYPOTHESES_3WAY
import os
import stat

__all__ = ["NA_PRIOR", "MAX_EPISODES", "SweepSpec", "apply_overrides", "load_spec", "default_config_path"]

NA_PRIOR = "n/a"
_RESERVED = ("planner", "goal", "prior", "driver", "seed")
MAX_EPISODES = 100_000
"""Largest sweep (episodes) run without ``--max-episodes``: the full driving table has 1,200; a sweep
above it is refused before anything is allocated (each episode holds ~1 kB before it runs)."""
MAX_CONFIG_BYTES = 1_000_000
"""Largest sweep spec file read (bytes); the shipped specs are ~2 kB."""
_TOP_KEYS = {
    "name", "description", "planners", "prior_independent", "drivers", "goals", "priors", "levels",
    "seeds", "seed_base", "episode", "salt", "imports", "warm_by", "scene", "rows_by",
}


# ------------------------------------------------------------------------------------------ spec
@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep declaration (see ``experiments/driving_table.toml`` for the format)."""

    name: str
    planners: tuple[str, ...]
    drivers: tuple[str, ...]
    goals: tuple[str, ...]
    priors: dict[str, float]
    levels: dict[str, dict[str, Any]]
    seeds: tuple[int, ...]
    prior_independent: tuple[str, ...] = ("safeguard-all",)
    episode: dict[str, Any] = field(default_factory=dict)
    salt: str = ""
    description: str = ""
    imports: tuple[str, ...] = ()
    warm_by: tuple[str, ...] = ("human_speed", "threshold", "confidence")
    rows_by: tuple[str, ...] = ()  # key fields (levels, "driver", "goal") that split the table's rows

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], source: str = "sweep config",
                  max_episodes: int | None = None) -> "SweepSpec":
        """Validate a raw mapping (parsed TOML); every problem is a ValueError naming the field. A sweep
        of more than ``max_episodes`` (default :data:`MAX_EPISODES`) episodes is refused before any
        episode (or seed list) is built."""
        unknown = sorted(set(raw) - _TOP_KEYS)
        if unknown:
            raise ValueError(f"{source}: unknown key(s) {unknown}; allowed: {sorted(_TOP_KEYS)}")
        name = _string(raw.get("name", "sweep"), "name", source)
        planners = _names(raw.get("planners"), "planners", source)
        drivers = _names(raw.get("drivers"), "drivers", source)
        goals = _names(raw.get("goals", list(HYPOTHESES)), "goals", source)
        scene = raw.get("scene", {})
        if not isinstance(scene, Mapping) or set(scene) - {"goals"}:
            raise ValueError(f"{source}: scene must be a table with the key 'goals' only, got {scene!r}")
        scene_goals = HYPOTHESES
        if "goals" in scene:  # the hypotheses of every episode; the true goal is swept over all of them
            scene_goals = _names(scene["goals"], "scene.goals", source)
            if scene_goals not in (HYPOTHESES, HYPOTHESES_3WAY):
                raise ValueError(f"{source}: scene.goals must be {list(HYPOTHESES)} or {list(HYPOTHESES_3WAY)}, "
                                 f"got {list(scene_goals)}")
            goals = scene_goals
        multi = _multi_scene(raw, source)
        if multi:
            bad = _bad_joint_goals(goals, raw)
            if bad:
                raise ValueError(f"{source}: goals {bad}: each must name one goal per human, comma-separated "
                                 f"(human goals: {' | '.join(','.join(h.goals) for h in MULTI_SCENES[multi])})")
        bad = [g for g in goals if g not in scene_goals] if not multi else []
        if bad:
            raise ValueError(f"{source}: goals {bad} unknown; allowed: {list(scene_goals)}")
        prior_indep = _names(raw.get("prior_independent", ["safeguard-all"]), "prior_independent", source,
                             allow_empty=True)
        priors_raw = raw.get("priors", {"correct": 0.8, "incorrect": 0.2, "uniform": 0.5})
        if not isinstance(priors_raw, Mapping) or not priors_raw:
            raise ValueError(f"{source}: priors must be a non-empty table kind = probability on the true goal")
        priors = _priors(priors_raw, multi, source)
        levels_raw = raw.get("levels", {})
        if not isinstance(levels_raw, Mapping):
            raise ValueError(f"{source}: levels must be a table of field -> {{level = value}}")
        levels: dict[str, dict[str, Any]] = {}
        for fname, lv in levels_raw.items():
            if fname in _RESERVED:
                raise ValueError(f"{source}: levels.{fname}: {fname!r} is a sweep axis of its own")
            if not isinstance(lv, Mapping) or not lv:
                raise ValueError(f"{source}: levels.{fname} must be a non-empty table level_name = number or [numbers]")
            levels[str(fname)] = {str(k): _level(v, f"levels.{fname}.{k}", source) for k, v in lv.items()}
        _check_size(raw.get("seeds", 1), levels, goals, planners, prior_indep, priors, drivers, source, max_episodes)
        seeds = _seeds(raw.get("seeds", 1), raw.get("seed_base", 0), source)
        episode = raw.get("episode", {})
        if not isinstance(episode, Mapping):
            raise ValueError(f"{source}: episode must be a table of fixed EpisodeConfig fields")
        if scene_goals != HYPOTHESES:
            if "goals" in episode and tuple(episode["goals"]) != scene_goals:
                raise ValueError(f"{source}: episode.goals contradicts scene.goals")
            episode = {**episode, "goals": list(scene_goals)}
        clash = sorted(set(episode) & (set(_RESERVED) | set(levels)))
        if clash:
            raise ValueError(f"{source}: episode fields {clash} are sweep axes; set them in their own key")
        return cls(
            name=name, planners=planners, drivers=drivers, goals=goals, priors=priors, levels=levels,
            seeds=seeds, prior_independent=prior_indep, episode=dict(episode),
            salt=_string(raw.get("salt", ""), "salt", source),
            description=_string(raw.get("description", ""), "description", source),
            imports=_names(raw.get("imports", []), "imports", source, allow_empty=True),
            warm_by=_names(raw.get("warm_by", ["human_speed", "threshold", "confidence"]), "warm_by", source,
                           allow_empty=True),
            rows_by=_rows_by(raw.get("rows_by", []), levels, source),
        )


def _priors(priors_raw: Mapping[str, Any], multi: str | None, source: str) -> dict[str, Any]:
    """``priors``: kind -> the probability on the true goal (several humans: one, or one per human)."""
    priors: dict[str, Any] = {}
    for kind, p in priors_raw.items():
        if kind == NA_PRIOR:
            raise ValueError(f"{source}: prior kind {NA_PRIOR!r} is reserved for prior-independent planners")
        if multi and isinstance(p, list):  # several humans: the probability on each one's true goal
            if len(p) != len(MULTI_SCENES[multi]) or not all(
                    not isinstance(v, bool) and isinstance(v, (int, float)) and 0.0 < v < 1.0 for v in p):
                raise ValueError(f"{source}: priors.{kind} must be one probability on the true goal in (0, 1), "
                                 f"or {len(MULTI_SCENES[multi])} (one per human of {multi!r}), got {p!r}")
            priors[str(kind)] = [float(v) for v in p]
            continue
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 < p < 1.0:
            raise ValueError(f"{source}: priors.{kind} (probability on the true goal) must lie in the open "
                             f"interval (0, 1), got {p!r}")
        priors[str(kind)] = float(p)
    return priors


def spec_scenes(raw: Mapping[str, Any]) -> list:
    """Every scene a spec names (``episode.scene``, else ``levels.scene``'s values)."""
    ep, lv = raw.get("episode", {}), raw.get("levels", {})
    out = [ep.get("scene", "highway")] if isinstance(ep, Mapping) else []
    if isinstance(lv, Mapping) and isinstance(lv.get("scene"), Mapping):
        out = list(lv["scene"].values())
    return out


def _multi_scene(raw: Mapping[str, Any], source: str) -> str | None:
    """The spec's several-human scene (the first of ``episode.scene`` / ``levels.scene``), else None; a spec
    mixing scenes of one and of several humans, or of different numbers of humans, is refused."""
    scenes = spec_scenes(raw)
    multi = [s for s in scenes if isinstance(s, str) and s in MULTI_SCENES]
    if not multi:
        return None
    if len(multi) != len(scenes) or len({len(MULTI_SCENES[s]) for s in multi}) != 1:
        raise ValueError(f"{source}: the scenes {scenes} mix one and several humans (or different numbers of "
                         "humans): one spec per kind")
    return multi[0]


def _bad_joint_goals(goals: Sequence[str], raw: Mapping[str, Any]) -> list[str]:
    """The ``goals`` entries of a several-human spec that are not one goal per human (comma-separated) in every
    scene of the spec."""
    scenes = [s for s in spec_scenes(raw) if s in MULTI_SCENES]
    bad = []
    for g in goals:
        parts = g.split(",")
        for sc in scenes:
            humans = MULTI_SCENES[sc]
            if len(parts) != len(humans) or any(p not in h.goals for p, h in zip(parts, humans)):
                bad.append(g)
                break
    return bad


def _rows_by(v: Any, levels: Mapping[str, Any], source: str) -> tuple[str, ...]:
    names = _names(v, "rows_by", source, allow_empty=True)
    bad = [n for n in names if n not in levels and n not in ("driver", "goal")]
    if bad:
        raise ValueError(f"{source}: rows_by {bad}: each must be a level ({', '.join(levels) or 'none'}), "
                         f"'driver' or 'goal'")
    return names


def _check_size(seeds: Any, levels: Mapping[str, Mapping], goals: tuple, planners: tuple, prior_indep: tuple,
                priors: Mapping, drivers: tuple, source: str, max_episodes: int | None) -> int:
    """The number of episodes the spec expands to, computed from the axis sizes alone (nothing is
    allocated); ValueError with the estimate if it exceeds ``max_episodes``."""
    limit = MAX_EPISODES if max_episodes is None else max_episodes
    if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1:
        raise ValueError(f"--max-episodes must be a positive integer, got {limit!r}")
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        n_seeds = max(seeds, 0)
    elif isinstance(seeds, (list, tuple)):
        n_seeds = len(seeds)
    else:
        return 0  # _seeds names the problem
    n_levels = math.prod(len(v) for v in levels.values())
    per_goal = sum(1 if p in prior_indep else len(priors) for p in planners) * len(drivers)
    n = n_seeds * n_levels * len(goals) * per_goal
    if n > limit:
        raise ValueError(f"{source}: the sweep would have {n:,} episodes ({n_seeds:,} seeds x {n_levels:,} level "
                         f"combinations x {len(goals)} goals x {per_goal} planner/prior/driver combinations), "
                         f"more than the limit of {limit:,}; pass --max-episodes {n} to run it anyway")
    return n


def _string(v: Any, name: str, source: str) -> str:
    if not isinstance(v, str):
        raise ValueError(f"{source}: {name} must be a string, got {v!r}")
    return v


def _names(v: Any, name: str, source: str, allow_empty: bool = False) -> tuple[str, ...]:
    if v is None:
        raise ValueError(f"{source}: {name} is required (a list of names)")
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, (list, tuple)) or not all(isinstance(x, str) and x for x in v):
        raise ValueError(f"{source}: {name} must be a list of non-empty strings, got {v!r}")
    if not v and not allow_empty:
        raise ValueError(f"{source}: {name} must not be empty")
    if len(set(v)) != len(v):
        raise ValueError(f"{source}: {name} has duplicates: {list(v)}")
    return tuple(v)


def _number(v: Any, name: str, source: str, lo: float = -math.inf, hi: float = math.inf,
            open_interval: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{source}: {name} must be a finite number, got {v!r}")
    inside = (lo < v < hi) if open_interval else (lo <= v <= hi)
    if not inside:
        lb, rb = ("(", ")") if open_interval else ("[", "]")
        raise ValueError(f"{source}: {name} = {v} outside the allowed range {lb}{lo}, {hi}{rb}")
    return float(v)


STRING_LEVELS = ("prediction", "execution", "admissible", "scene")
"""EpisodeConfig fields whose levels are names (the other levels are numbers or lists of numbers)."""


def _level(v: Any, name: str, source: str) -> float | list[float] | str:
    """A level value: a finite number, a non-empty list of them (e.g. a start pose), or, for the fields of
    :data:`STRING_LEVELS`, a name (e.g. a prediction kind)."""
    if isinstance(v, str) and v and name.split(".")[1] in STRING_LEVELS:
        return v
    if isinstance(v, (list, tuple)):
        if not v:
            raise ValueError(f"{source}: {name} must be a number or a non-empty list of numbers")
        return [_number(x, f"{name}[{i}]", source) for i, x in enumerate(v)]
    return _number(v, name, source)


def _seeds(v: Any, base: Any, source: str) -> tuple[int, ...]:
    if isinstance(base, bool) or not isinstance(base, int) or base < 0:
        raise ValueError(f"{source}: seed_base must be an integer >= 0, got {base!r}")
    if isinstance(v, int) and not isinstance(v, bool):
        if v < 1:
            raise ValueError(f"{source}: seeds = {v}: a count must be >= 1 (or give a list of seeds)")
        return tuple(range(base, base + v))
    if isinstance(v, (list, tuple)) and v and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                                                  for s in v):
        if len(set(v)) != len(v):
            raise ValueError(f"{source}: seeds has duplicates: {list(v)}")
        return tuple(v)
    raise ValueError(f"{source}: seeds must be a count >= 1 or a non-empty list of integers >= 0, got {v!r}")


def apply_overrides(raw: Mapping[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Apply ``KEY=VALUE`` overrides (dotted keys, TOML values; bare words are strings) to a copy."""
    out = json.loads(json.dumps(raw))  # deep copy of plain TOML data
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} must look like KEY=VALUE (e.g. seeds=3, priors.correct=0.9)")
        key, text = (s.strip() for s in item.split("=", 1))
        if not key or any(not part for part in key.split(".")):
            raise ValueError(f"override {item!r}: empty key")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ValueError(f"override {item!r}: {part!r} is not a table")
            node = nxt
        node[parts[-1]] = value
    return out


def load_spec(path: str | Path, overrides: Iterable[str] = (), max_episodes: int | None = None) -> SweepSpec:
    """Read a TOML sweep spec, apply overrides, validate (see :meth:`SweepSpec.from_dict`). Only a
    regular file of at most :data:`MAX_CONFIG_BYTES` is read (a FIFO would block, ``/dev/zero`` never
    ends)."""
    path = Path(path)

    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ValueError(f"sweep config {path} does not exist") from None
    except OSError as e:
        raise ValueError(f"sweep config {path}: cannot be read ({e.strerror or e})") from None
    if stat.S_ISDIR(st.st_mode):
        raise ValueError(f"sweep config {path} is a folder, expected a TOML file")
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"sweep config {path} is not a regular file (a device, FIFO or socket); expected a TOML file")
    if st.st_size > MAX_CONFIG_BYTES:
        raise ValueError(f"sweep config {path} has {st.st_size:,} bytes, more than {MAX_CONFIG_BYTES:,}; "
                         f"not a sweep spec")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ValueError(f"sweep config {path} is not UTF-8 text") from None
    except OSError as e:
        raise ValueError(f"sweep config {path}: cannot be read ({e.strerror or e})") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"sweep config {path} is not valid TOML: {e}") from None
    return SweepSpec.from_dict(apply_overrides(raw, overrides), source=str(path), max_episodes=max_episodes)


def default_config_path(quick: bool = False) -> Path:
    """The shipped ``driving_table[_quick].toml`` (package data in :mod:`contingency.configs`; a source
    checkout links them as ``experiments/driving_table[_quick].toml``)."""
    return config_path("driving_table_quick" if quick else "driving_table")
