"""Running ONE episode: the default episode function (the real closed loop), its warm-up, resolving an
injected ``"module:function"``, and ``execute_episode`` (never raises: every failure is data)."""
from __future__ import annotations

import importlib
import os
import sys
import json
import time
import traceback
from typing import Any, Callable, Iterable, Mapping, Sequence

from contingency.episode.config import EpisodeConfig
from contingency.episode.run import run_episode
from contingency.episode.scenes import SCENES
from contingency.sweep.store import STATUS_FAILED, STATUS_OK
from contingency import interrupts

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
    return run_episode(EpisodeConfig(**params)).to_dict(traces=False)


def warm_real_episode(params: dict[str, Any]) -> dict[str, Any]:
    """Build the human model and TTL oracle the episode ``params`` will use (reach solves them once
    and caches them on disk; this process keeps them in memory too)."""
    t0 = time.perf_counter()
    cfg = EpisodeConfig(**params)
    return {**SCENES[cfg.scene].warm(cfg), "warm_s": time.perf_counter() - t0}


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
    """Import plug-in modules (they register planners/drivers on import); ValueError if one fails.
    The current folder is searched too (after the installed packages), so a plug-in file beside the
    user needs no ``PYTHONPATH``."""
    modules = list(modules)
    if modules:
        try:
            cwd = os.getcwd()
        except FileNotFoundError:  # the working folder was deleted: nothing to search there
            cwd = None
        if cwd is not None and cwd not in sys.path and "" not in sys.path:
            sys.path.append(cwd)
    for mod in modules:
        try:
            importlib.import_module(mod)
        except ImportError as e:
            raise ValueError(f"imports: cannot import plug-in module {mod!r} ({e})") from None
        except SystemExit as e:  # sys.exit() at import time: the module refused to load
            raise ValueError(f"imports: plug-in module {mod!r} called sys.exit({e.code}) while it was imported") from None
        except KeyboardInterrupt:
            raise
        except BaseException as e:  # noqa: BLE001 - SyntaxError, RuntimeError, AttributeError, ... at import
            where = f" (line {e.lineno})" if isinstance(e, SyntaxError) and e.lineno else ""
            raise ValueError(f"imports: plug-in module {mod!r} failed while it was imported: "
                             f"{type(e).__name__}{where}: {e}") from None


def execute_episode(fn: EpisodeFn | str, params: dict[str, Any],
                    imports: Sequence[str] = ()) -> tuple[str, dict | None, str | None, float]:
    """Run one episode and never raise: ``(status, record, error, elapsed_s)``.

    Runs in worker processes (after importing the spec's plug-in modules there); any exception
    from the episode, ``SystemExit`` included, becomes a ``"failed"`` result. An interrupt (SIGINT or
    SIGTERM, also one that CasADi swallowed or turned into another exception) is never a result: it
    raises :class:`contingency.interrupts.Interrupted`.
    """
    t0 = time.perf_counter()
    try:
        interrupts.check()
        import_modules(imports)
        f = _import_fn(fn) if isinstance(fn, str) else fn
        with interrupts.running():
            record = f(dict(params))
        interrupts.check()
        if hasattr(record, "to_dict") and not isinstance(record, Mapping):
            record = record.to_dict()
        if not isinstance(record, Mapping):
            raise TypeError(f"episode function returned {type(record).__name__}, expected a mapping")
        record = json.loads(json.dumps(dict(record), default=_jsonable))
        return STATUS_OK, record, None, time.perf_counter() - t0
    except BaseException as e:  # noqa: BLE001 - every episode failure is data, not a crash of the sweep
        if interrupts.is_interrupt(e):
            raise interrupts.Interrupted(interrupts.requested()) from None
        err = f"{type(e).__name__}: {e}"
        if not isinstance(e, Exception):  # SystemExit & co. (a plug-in): name the planner of the episode
            err += f" (raised while running planner {params.get('planner')!r})"
        err += f"\n{traceback.format_exc(limit=8)}"
        return STATUS_FAILED, None, err, time.perf_counter() - t0
