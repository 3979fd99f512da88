"""Sweeps of closed-loop intersection episodes: spec (TOML + overrides), expansion, execution.

A sweep spec names the axes: planners, drivers, true goals, prior kinds (probability on the TRUE
goal, converted to b("straight") per episode), named levels of any episode field (numbers or lists
of numbers: robot and human initial speed, the human's start pose) and seeds. ``expand`` turns it into episodes, each with a key (the sweep
coordinates), the exact ``EpisodeConfig`` keyword arguments and a configuration hash. ``run_sweep``
executes the episodes not yet in the store on a local process pool (spawn context) or a
dask.distributed cluster, storing each result the moment it arrives, in the parent process only.
Results depend only on the episode parameters, never on the backend or the order of completion.

The function that runs ONE episode is injectable (a callable or ``"module:function"``); the default
builds ``contingency.episode.config.EpisodeConfig(**params)`` and returns ``run_episode(cfg).to_dict(traces=False)``.
Plug-in modules listed in the spec's ``imports`` are imported in the parent and in every worker.

Layout: :mod:`~contingency.sweep.spec` (the spec), :mod:`~contingency.sweep.expand` (episodes and the
checks before a run), :mod:`~contingency.sweep.runners` (one episode), :mod:`~contingency.sweep.executors`
(inline / process pool / dask behind ``run(todo, record)``), :mod:`~contingency.sweep.run` (``run_sweep``),
:mod:`~contingency.sweep.cli` (arguments and ``python -m contingency.sweep``), :mod:`~contingency.sweep.store`
(the episode store). The names in ``__all__`` are the package's public interface, importable from here.
"""
from __future__ import annotations

from contingency.sweep.cli import add_sweep_arguments, default_workers, main, spec_from_args, sweep_command
from contingency.sweep.executors import (SCHEDULER_CONNECT_TIMEOUT_S, DaskExecutor, Executor, InlineExecutor,
                                         PoolExecutor, SweepInterrupted, make_executor)
from contingency.sweep.expand import (Episode, check_sweep, expand, prior_b_straight, prior_belief, validate_episode_configs,
                                      validate_names)
from contingency.sweep.run import SweepReport, run_sweep
from contingency.sweep.runners import (DEFAULT_EPISODE_FN, DEFAULT_WARMUP_FN, EpisodeFn, execute_episode,
                                       import_modules, resolve_episode_fn, run_real_episode, warm_real_episode)
from contingency.sweep.spec import MAX_EPISODES, NA_PRIOR, SweepSpec, apply_overrides, default_config_path, load_spec

__all__ = [
    "prior_belief",
    "NA_PRIOR",
    "MAX_EPISODES",
    "DEFAULT_EPISODE_FN",
    "DEFAULT_WARMUP_FN",
    "EpisodeFn",
    "SCHEDULER_CONNECT_TIMEOUT_S",
    "default_workers",
    "prior_b_straight",
    "warm_real_episode",
    "SweepSpec",
    "Episode",
    "SweepReport",
    "load_spec",
    "apply_overrides",
    "expand",
    "validate_names",
    "check_sweep",
    "validate_episode_configs",
    "SweepInterrupted",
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
    "Executor",
    "InlineExecutor",
    "PoolExecutor",
    "DaskExecutor",
    "make_executor",
]
