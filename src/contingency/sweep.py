"""Sweeps of closed-loop intersection episodes: spec (TOML + overrides), expansion, execution.

A sweep spec names the axes: planners, drivers, true goals, prior kinds (probability on the TRUE
goal, converted to b("straight") per episode), named levels of any episode field (numbers or lists
of numbers: robot and human initial speed, the human's start pose) and seeds. ``expand`` turns it into episodes, each with a key (the sweep
coordinates), the exact ``EpisodeConfig`` keyword arguments and a configuration hash. ``run_sweep``
executes the episodes not yet in the store on a local process pool (spawn context) or a
dask.distributed cluster, storing each result the moment it arrives, in the parent process only.
Results depend only on the episode parameters, never on the backend or the order of completion.

The function that runs ONE episode is injectable (a callable or ``"module:function"``); the default
builds ``contingency.episode.EpisodeConfig(**params)`` and returns ``run_episode(cfg).to_dict(traces=False)``.
Plug-in modules listed in the spec's ``imports`` are imported in the parent and in every worker.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import importlib
import itertools
import json
import math
import multiprocessing
import sys
import time
import tomllib
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from contingency.store import STATUS_FAILED, STATUS_OK, EpisodeStore, canonical_json, code_version, config_hash

__all__ = [
    "GOALS",
    "NA_PRIOR",
    "DEFAULT_EPISODE_FN",
    "SweepSpec",
    "Episode",
    "SweepReport",
    "load_spec",
    "apply_overrides",
    "expand",
    "validate_names",
    "run_sweep",
    "run_real_episode",
    "resolve_episode_fn",
    "execute_episode",
    "import_modules",
    "default_config_path",
    "add_sweep_arguments",
    "spec_from_args",
    "sweep_command",
    "main",
]

GOALS = ("straight", "left")
GOALS_3WAY = ("straight", "left", "right")  # scene.goals = [...]: three-way intent (issue 14)
NA_PRIOR = "n/a"
DEFAULT_EPISODE_FN = "contingency.sweep:run_real_episode"
DEFAULT_WARMUP_FN = "contingency.sweep:warm_real_episode"
_RESERVED = ("planner", "goal", "prior", "driver", "seed")
_TOP_KEYS = {
    "name", "description", "planners", "prior_independent", "drivers", "goals", "priors", "levels",
    "seeds", "seed_base", "episode", "salt", "imports", "warm_by", "scene",
}
EpisodeFn = Callable[[dict[str, Any]], Mapping[str, Any]]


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

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], source: str = "sweep config") -> "SweepSpec":
        """Validate a raw mapping (parsed TOML); every problem is a ValueError naming the field."""
        unknown = sorted(set(raw) - _TOP_KEYS)
        if unknown:
            raise ValueError(f"{source}: unknown key(s) {unknown}; allowed: {sorted(_TOP_KEYS)}")
        name = _string(raw.get("name", "sweep"), "name", source)
        planners = _names(raw.get("planners"), "planners", source)
        drivers = _names(raw.get("drivers"), "drivers", source)
        goals = _names(raw.get("goals", list(GOALS)), "goals", source)
        scene = raw.get("scene", {})
        if not isinstance(scene, Mapping) or set(scene) - {"goals"}:
            raise ValueError(f"{source}: scene must be a table with the key 'goals' only, got {scene!r}")
        scene_goals = GOALS
        if "goals" in scene:  # the hypotheses of every episode; the true goal is swept over all of them
            scene_goals = _names(scene["goals"], "scene.goals", source)
            if scene_goals not in (GOALS, GOALS_3WAY):
                raise ValueError(f"{source}: scene.goals must be {list(GOALS)} or {list(GOALS_3WAY)}, "
                                 f"got {list(scene_goals)}")
            goals = scene_goals
        bad = [g for g in goals if g not in scene_goals]
        if bad:
            raise ValueError(f"{source}: goals {bad} unknown; allowed: {list(scene_goals)}")
        prior_indep = _names(raw.get("prior_independent", ["safeguard-all"]), "prior_independent", source,
                             allow_empty=True)
        priors_raw = raw.get("priors", {"correct": 0.8, "incorrect": 0.2, "uniform": 0.5})
        if not isinstance(priors_raw, Mapping) or not priors_raw:
            raise ValueError(f"{source}: priors must be a non-empty table kind = probability on the true goal")
        priors: dict[str, float] = {}
        for kind, p in priors_raw.items():
            if kind == NA_PRIOR:
                raise ValueError(f"{source}: prior kind {NA_PRIOR!r} is reserved for prior-independent planners")
            priors[str(kind)] = _number(p, f"priors.{kind}", source, lo=0.0, hi=1.0, open_interval=True)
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
        seeds = _seeds(raw.get("seeds", 1), raw.get("seed_base", 0), source)
        episode = raw.get("episode", {})
        if not isinstance(episode, Mapping):
            raise ValueError(f"{source}: episode must be a table of fixed EpisodeConfig fields")
        if scene_goals != GOALS:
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
        )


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


def _level(v: Any, name: str, source: str) -> float | list[float]:
    """A level value: a finite number, or a non-empty list of them (e.g. a start pose)."""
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


def load_spec(path: str | Path, overrides: Iterable[str] = ()) -> SweepSpec:
    """Read a TOML sweep spec, apply overrides, validate."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"sweep config {path} does not exist") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"sweep config {path} is not valid TOML: {e}") from None
    return SweepSpec.from_dict(apply_overrides(raw, overrides), source=str(path))


def default_config_path(quick: bool = False) -> Path:
    """``experiments/driving_table[_quick].toml`` of this source checkout."""
    name = "driving_table_quick.toml" if quick else "driving_table.toml"
    return Path(__file__).resolve().parents[2] / "experiments" / name


# ------------------------------------------------------------------------------------ expansion
@dataclass(frozen=True)
class Episode:
    """One episode of a sweep: coordinates, EpisodeConfig keyword arguments and their hash."""

    key: dict[str, Any]
    params: dict[str, Any]
    config_hash: str


def prior_b_straight(goal: str, p_true: float) -> float:
    """b("straight") of a prior that puts ``p_true`` on the true goal ``goal``."""
    if goal not in GOALS:
        raise ValueError(f"goal must be one of {list(GOALS)}, got {goal!r}")
    return p_true if goal == "straight" else 1.0 - p_true


def prior_belief(goal: str, p_true: float | None, goals: tuple) -> list[float]:
    """Initial belief over ``goals`` with ``p_true`` on the true goal and the rest split equally
    (``p_true=None``: uniform), for scenes with more than two goals."""
    n = len(goals)
    if p_true is None:
        return [1.0 / n] * n
    return [p_true if g == goal else (1.0 - p_true) / (n - 1) for g in goals]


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
                        scene_goals = tuple(spec.episode.get("goals", GOALS))
                        if len(scene_goals) > 2:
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
                            if len(scene_goals) > 2:  # three-way: the full initial belief
                                params["belief0"] = prior_belief(goal, p_true, scene_goals)
                            h = config_hash(params, salt=spec.salt + "|" + salt)
                            out.append(Episode(key=key, params=params, config_hash=h))
    if len({e.config_hash for e in out}) != len(out):
        raise ValueError(f"sweep {spec.name!r}: two episodes have identical parameters (duplicate levels?)")
    return out


# ----------------------------------------------------------------------------------- validation
def _registered_planners() -> set[str]:
    from contingency.planners import available_planners

    return set(available_planners())


def _registered_drivers() -> set[str]:
    from contingency.drivers import available_drivers

    return set(available_drivers())


def _episode_fields() -> set[str] | None:
    import dataclasses

    from contingency.episode import EpisodeConfig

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


# ------------------------------------------------------------------------------------ execution
def run_real_episode(params: dict[str, Any]) -> dict[str, Any]:
    """Run one real closed-loop episode: ``run_episode(EpisodeConfig(**params)).to_dict(traces=False)``.

    The stored record keeps the belief trace but not the per-step state trajectories.
    """
    from contingency.episode import EpisodeConfig, run_episode

    return run_episode(EpisodeConfig(**params)).to_dict(traces=False)


def warm_real_episode(params: dict[str, Any]) -> dict[str, Any]:
    """Build the human model and TTL oracle the episode ``params`` will use (reach solves them once
    and caches them on disk; this process keeps them in memory too)."""
    from contingency.episode import EpisodeConfig, get_oracle
    from contingency.world import load_human_model

    t0 = time.perf_counter()
    cfg = EpisodeConfig(**params)
    preset = "highway" if len(cfg.goals) == 2 else "highway-3way"  # three-way intent: the 5-D analysis
    get_oracle(load_human_model(cfg.human_speed, preset=preset), threshold=cfg.threshold, confidence=cfg.confidence)
    return {"human_speed": cfg.human_speed, "warm_s": time.perf_counter() - t0}


def resolve_episode_fn(fn: EpisodeFn | str | None) -> tuple[EpisodeFn | str, str]:
    """(callable or import path, identity string) for an episode function spec."""
    if fn is None:
        fn = DEFAULT_EPISODE_FN
    if isinstance(fn, str):
        _import_fn(fn)  # fail early on a bad path
        return fn, fn
    if not callable(fn):
        raise ValueError(f"episode_fn must be callable or 'module:function', got {fn!r}")
    return fn, f"{fn.__module__}:{fn.__qualname__}"


def _import_fn(path: str) -> EpisodeFn:
    mod, sep, name = path.partition(":")
    if not sep or not mod or not name:
        raise ValueError(f"episode function {path!r} must look like 'package.module:function'")
    try:
        obj: Any = importlib.import_module(mod)
    except ImportError as e:
        raise ValueError(f"episode function {path!r}: cannot import {mod!r} ({e})") from None
    for part in name.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            raise ValueError(f"episode function {path!r}: {mod!r} has no {name!r}")
    if not callable(obj):
        raise ValueError(f"episode function {path!r} is not callable")
    return obj


def _jsonable(obj: Any) -> Any:
    """Numpy scalars/arrays to Python; everything else as json allows."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if hasattr(obj, "item"):
        return obj.item()
    raise TypeError(f"record value of type {type(obj).__name__} is not JSON-serialisable")


def import_modules(modules: Iterable[str]) -> None:
    """Import plug-in modules (they register planners/drivers on import); ValueError if one fails."""
    for mod in modules:
        try:
            importlib.import_module(mod)
        except ImportError as e:
            raise ValueError(f"imports: cannot import plug-in module {mod!r} ({e})") from None


def execute_episode(fn: EpisodeFn | str, params: dict[str, Any],
                    imports: Sequence[str] = ()) -> tuple[str, dict | None, str | None, float]:
    """Run one episode and never raise: ``(status, record, error, elapsed_s)``.

    Runs in worker processes (after importing the spec's plug-in modules there); any exception
    from the episode becomes a ``"failed"`` result.
    """
    t0 = time.perf_counter()
    try:
        import_modules(imports)
        f = _import_fn(fn) if isinstance(fn, str) else fn
        record = f(dict(params))
        if hasattr(record, "to_dict") and not isinstance(record, Mapping):
            record = record.to_dict()
        if not isinstance(record, Mapping):
            raise TypeError(f"episode function returned {type(record).__name__}, expected a mapping")
        record = json.loads(json.dumps(dict(record), default=_jsonable))
        return STATUS_OK, record, None, time.perf_counter() - t0
    except Exception as e:  # noqa: BLE001 - every episode failure is data, not a crash of the sweep
        err = f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=8)}"
        return STATUS_FAILED, None, err, time.perf_counter() - t0


@dataclass(frozen=True)
class SweepReport:
    """What one ``run_sweep`` call did."""

    name: str
    total: int
    skipped: int
    ran: int
    failed: int
    elapsed_s: float
    hashes: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (without the hash list)."""
        return {"sweep": self.name, "total": self.total, "skipped": self.skipped, "ran": self.ran,
                "failed": self.failed, "elapsed_s": round(self.elapsed_s, 3)}


def run_sweep(
    spec: SweepSpec,
    store: EpisodeStore,
    *,
    episode_fn: EpisodeFn | str | None = None,
    workers: int = 1,
    scheduler: Any = None,
    progress: bool = True,
    retry_failed: bool = False,
    known_planners: Iterable[str] | None = None,
    known_drivers: Iterable[str] | None = None,
    known_fields: Iterable[str] | None = None,
    warmup_fn: EpisodeFn | str | None = None,
) -> SweepReport:
    """Run (or resume) the sweep: every episode of ``spec`` whose hash is not yet in ``store``.

    ``workers``: process-pool size (0 = run inline in this process). ``scheduler``: a dask
    scheduler address (or a ``distributed.Client``); when given, the episodes run on that cluster.
    With the default episode function, planner/driver names and episode fields are checked against
    the registries before anything runs; with an injected function, against ``known_*`` if given.

    Before the episodes, ``warmup_fn`` (default with the default episode function: build the TTL
    analysis) runs once per distinct value of the ``spec.warm_by`` fields among the episodes to
    run, all in parallel, so that workers do not solve the same analysis at the same time; a
    failing warm-up is reported on stderr and the episodes then fail (and are stored) on their own.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ValueError(f"workers must be an integer >= 0, got {workers!r}")
    import_modules(spec.imports)
    fn, identity = resolve_episode_fn(episode_fn)
    if warmup_fn is None and identity == DEFAULT_EPISODE_FN:
        warmup_fn = DEFAULT_WARMUP_FN
    warm = resolve_episode_fn(warmup_fn)[0] if warmup_fn is not None else None
    if identity == DEFAULT_EPISODE_FN:
        validate_names(spec, _registered_planners() if known_planners is None else known_planners,
                       _registered_drivers() if known_drivers is None else known_drivers)
        known_fields = _episode_fields() if known_fields is None else known_fields
    validate_names(spec, known_planners, known_drivers, known_fields)
    episodes = expand(spec, salt=identity)
    if retry_failed:
        failed_before = store.hashes(STATUS_FAILED)
        store.delete(e.config_hash for e in episodes if e.config_hash in failed_before)
    done = store.hashes()
    todo = [e for e in episodes if e.config_hash not in done]
    warm_params = _warm_groups(todo, spec.warm_by) if warm is not None else []
    t0 = time.perf_counter()
    version = code_version() if todo else None
    bar = _progress(spec.name, len(episodes), len(episodes) - len(todo), progress)
    failed = 0

    def record(ep: Episode, result: tuple[str, dict | None, str | None, float]) -> None:
        nonlocal failed
        status, rec, err, elapsed = result
        store.put(ep.config_hash, ep.key, ep.params, status, rec, err, elapsed, code_version=version)
        failed += status == STATUS_FAILED
        if failed:
            bar.set_postfix(failed=failed, refresh=False)
        elif warm_params:
            bar.set_postfix_str("", refresh=False)
        bar.update(1)

    if todo and warm_params:
        bar.set_postfix_str(f"warm-up: {len(warm_params)} analysis(es)")
    try:
        if not todo:
            pass
        elif scheduler is not None:
            _run_dask(fn, spec.imports, todo, scheduler, record, (warm, warm_params))
        elif workers == 0:
            _report_warm([execute_episode(warm, p, spec.imports) for p in warm_params])
            for ep in todo:
                record(ep, execute_episode(fn, ep.params, spec.imports))
        else:
            _run_pool(fn, spec.imports, todo, workers, record, (warm, warm_params))
    finally:
        bar.close()
    return SweepReport(spec.name, len(episodes), len(episodes) - len(todo), len(todo), failed,
                       time.perf_counter() - t0, tuple(e.config_hash for e in episodes))


def _warm_groups(todo: Sequence[Episode], fields: Sequence[str]) -> list[dict[str, Any]]:
    """The first episode's parameters for each distinct value of ``fields`` (empty if no fields)."""
    if not fields:
        return []
    groups: dict[str, dict[str, Any]] = {}
    for ep in todo:
        groups.setdefault(canonical_json([ep.params.get(f) for f in fields]), ep.params)
    return list(groups.values())


def _report_warm(results: Iterable[tuple[str, dict | None, str | None, float]]) -> None:
    for status, _rec, err, _elapsed in results:
        if status != STATUS_OK:
            print(f"warning: warm-up failed: {(err or '').splitlines()[0]}", file=sys.stderr)


def _progress(name: str, total: int, initial: int, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc=name, unit="ep", disable=not enabled,
                file=sys.stderr, dynamic_ncols=True, smoothing=0.1)


def _run_pool(fn: EpisodeFn | str, imports: Sequence[str], todo: Sequence[Episode], workers: int,
              record: Callable[[Episode, tuple], None], warmup: tuple = (None, [])) -> None:
    """Process pool with at most ``workers`` episodes in flight.

    If a worker process dies (segfault, OOM kill), the pool is rebuilt; every episode that was in
    flight becomes a suspect and is retried alone; a suspect that kills its worker again is stored
    as a failure. Everything else carries on.
    """
    ctx = multiprocessing.get_context("spawn")
    queue = list(reversed(todo))  # pop() from the end = original order
    suspects: list[Episode] = []
    while queue or suspects:
        pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
        in_flight: dict[cf.Future, Episode] = {}
        broken = False
        try:
            warm, warm_params = warmup
            if warm is not None and warm_params:
                futs = [pool.submit(execute_episode, warm, p, imports) for p in warm_params]
                _report_warm(_pool_results(futs))
                warmup = (None, [])
                if any(isinstance(f.exception(), cf.process.BrokenProcessPool) for f in futs):
                    broken = True
                    continue  # a fresh pool for the episodes
            while queue or suspects or in_flight:
                if not in_flight and suspects:
                    ep = suspects.pop()
                    fut = pool.submit(execute_episode, fn, ep.params, imports)
                    try:
                        record(ep, fut.result())
                    except cf.process.BrokenProcessPool:
                        record(ep, (STATUS_FAILED, None, "worker process died while running this episode "
                                                         "(twice, once alone)", 0.0))
                        broken = True
                        break
                    continue
                while queue and len(in_flight) < workers and not suspects:
                    ep = queue.pop()
                    in_flight[pool.submit(execute_episode, fn, ep.params, imports)] = ep
                if not in_flight:
                    continue
                finished, _ = cf.wait(in_flight, return_when=cf.FIRST_COMPLETED)
                for fut in finished:
                    ep = in_flight.pop(fut)
                    try:
                        result = fut.result()
                    except cf.process.BrokenProcessPool:
                        suspects.append(ep)
                        broken = True
                        continue
                    record(ep, result)
                if broken:
                    suspects.extend(in_flight.values())
                    break
        finally:
            pool.shutdown(wait=not broken, cancel_futures=True)
        if not broken:
            return


def _pool_results(futures: Sequence[cf.Future]) -> list[tuple]:
    out = []
    for f in futures:
        try:
            out.append(f.result())
        except Exception as e:  # noqa: BLE001 - a dead warm-up worker only costs the warm-up
            out.append((STATUS_FAILED, None, f"{type(e).__name__}: {e}", 0.0))
    return out


def _run_dask(fn: EpisodeFn | str, imports: Sequence[str], todo: Sequence[Episode], scheduler: Any,
              record: Callable[[Episode, tuple], None], warmup: tuple = (None, [])) -> None:
    """Submit every episode to a dask.distributed cluster; store results as they complete."""
    from distributed import Client, as_completed

    own = not isinstance(scheduler, Client)
    try:
        client = Client(scheduler) if own else scheduler
    except (OSError, TimeoutError) as e:
        raise ValueError(f"--scheduler {scheduler!r}: cannot connect to a dask scheduler there ({e})") from None
    try:
        warm, warm_params = warmup
        if warm is not None and warm_params:
            wf = [client.submit(execute_episode, warm, p, imports, pure=False) for p in warm_params]
            _report_warm(_pool_results(wf))
        futures = {client.submit(execute_episode, fn, ep.params, imports, pure=False): ep for ep in todo}
        for fut in as_completed(futures):
            ep = futures[fut]
            try:
                result = fut.result()
            except Exception as e:  # noqa: BLE001 - a killed worker is a failed episode, not a dead sweep
                result = (STATUS_FAILED, None, f"{type(e).__name__} on the cluster: {e}", 0.0)
            record(ep, result)
            fut.release()
    finally:
        if own:
            client.close()


# ------------------------------------------------------------------------------------------ CLI
def add_sweep_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments shared by ``contingency table`` and ``python -m contingency.sweep``."""
    g = parser.add_argument_group("sweep")
    g.add_argument("--config", type=Path, default=None,
                   help="sweep spec (TOML); default experiments/driving_table[_quick].toml")
    g.add_argument("--quick", action="store_true", help="the small sweep (experiments/driving_table_quick.toml)")
    g.add_argument("--seeds", type=int, default=None, help="number of seeds per cell (overrides the config)")
    g.add_argument("--planners", default=None, help="comma-separated planner names (overrides the config)")
    g.add_argument("--drivers", default=None, help="comma-separated driver names (overrides the config)")
    g.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config key, dotted, TOML value (e.g. levels.robot_speed.fast=4.0)")
    g.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: number of CPUs; 0 = inline)")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on this dask.distributed scheduler (e.g. tcp://host:8786) instead")
    g.add_argument("--store", type=Path, default=None, help="episode store (sqlite); default OUT/episodes.sqlite")
    g.add_argument("--retry-failed", action="store_true", help="re-run episodes stored as failures")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g.add_argument("--episode-fn", default=None, metavar="MODULE:FUNCTION",
                   help="function that runs one episode (default: contingency.episode.run_episode)")


def spec_from_args(args: argparse.Namespace) -> SweepSpec:
    """The sweep spec named by parsed arguments, with their overrides applied."""
    if args.seeds is not None and args.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
    path = args.config if args.config is not None else default_config_path(args.quick)
    overrides = list(args.overrides)
    if args.seeds is not None:
        overrides.append(f"seeds={args.seeds}")
    for name in ("planners", "drivers"):
        value = getattr(args, name)
        if value is not None:
            items = [s.strip() for s in value.split(",") if s.strip()]
            overrides.append(f"{name}={json.dumps(items)}")
    return load_spec(path, overrides)


def default_workers(args: argparse.Namespace) -> int:
    """``--workers`` or the CPU count."""
    if args.workers is not None:
        if args.workers < 0:
            raise ValueError(f"--workers must be >= 0, got {args.workers}")
        return args.workers
    return max(1, multiprocessing.cpu_count())


def sweep_command(args: argparse.Namespace, default_out: Path | None = None) -> tuple[SweepSpec, Path, SweepReport]:
    """Run/resume the sweep named by ``args``; returns (spec, store path, report)."""
    spec = spec_from_args(args)
    store_path = args.store
    if store_path is None:
        out = getattr(args, "out", None) or default_out or Path("results") / spec.name
        store_path = Path(out) / "episodes.sqlite"
    with EpisodeStore(store_path) as store:
        report = run_sweep(spec, store, episode_fn=args.episode_fn, workers=default_workers(args),
                           scheduler=args.scheduler, progress=not args.no_progress,
                           retry_failed=args.retry_failed)
    return spec, store_path, report


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m contingency.sweep``: run or resume a sweep and print a one-line JSON summary."""
    parser = argparse.ArgumentParser(prog="python -m contingency.sweep", description=main.__doc__)
    add_sweep_arguments(parser)
    parser.add_argument("--out", type=Path, default=None, help="folder of the default store")
    args = parser.parse_args(argv)
    try:
        _spec, store_path, report = sweep_command(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(canonical_json({**report.to_dict(), "store": str(store_path)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
