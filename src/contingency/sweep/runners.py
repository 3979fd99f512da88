"""Running ONE episode: the default episode function (the real closed loop), its warm-up, resolving an
injected ``"module:function"``, and ``execute_episode`` (never raises: every failure is data)."""
from __future__ import annotations

import importlib
import json
import time
import traceback
from typing import Any, Callable, Iterable, Mapping, Sequence

from contingency.sweep.store import STATUS_FAILED, STATUS_OK

__all__ = ["DEFAULT_EPISODE_FN", "DEFAULT_WARMUP_FN", "EpisodeFn", "run_real_episode", "warm_real_episode",
           "resolve_episode_fn", "import_modules", "execute_episode"]

# the identity of the default episode function is part of every episode's hash: keep this string
DEFAULT_EPISODE_FN = "contingency.sweep:run_real_episode"
DEFAULT_WARMUP_FN = "contingency.sweep:warm_real_episode"
EpisodeFn = Callable[[dict[str, Any]], Mapping[str, Any]]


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
    from contingency.episode.setup import episode_model, oracle_options

    t0 = time.perf_counter()
    cfg = EpisodeConfig(**params)
    if cfg.scene == "paper":  # the paper scene's TTL model is reach's reference preset
        from contingency.paper.scene import paper_ttl_s

        paper_ttl_s(cfg.prior, cfg.threshold, cfg.confidence)
        return {"scene": "paper", "warm_s": time.perf_counter() - t0}
    get_oracle(episode_model(cfg), threshold=cfg.threshold, confidence=cfg.confidence, **oracle_options(cfg))  # three goals: the 5-D analysis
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
