"""The sweep's command-line arguments (shared with ``contingency table``) and ``python -m contingency.sweep``."""
from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing
from pathlib import Path
from typing import Callable, Sequence

from contingency.configs import config_path
from contingency.report.outputs import check_creatable, check_output_dir, path_arg
from contingency.sweep.store import EpisodeStore, canonical_json
from contingency.sweep.expand import check_sweep
from contingency.sweep.run import SweepReport, run_sweep
from contingency.sweep.spec import MAX_EPISODES, SweepSpec, default_config_path, load_spec
from contingency.report.outputs import cli_error
from reach.cli import HelpFormatter

__all__ = ["add_sweep_arguments", "spec_from_args", "default_workers", "default_out", "sweep_command", "main"]


MAX_WORKERS = 256
"""Largest ``--workers`` (local processes; each holds ~300 MB once its planner is built)."""


def add_sweep_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments shared by ``contingency table`` and ``python -m contingency.sweep``."""
    g = parser.add_argument_group("sweep")
    g.add_argument("--config", type=path_arg, default=None, metavar="TOML",
                   help="sweep spec (default: the shipped driving_table.toml; with --quick driving_table_quick.toml; "
                        "with --scene paper paper_table.toml; copies in experiments/)")
    g.add_argument("--quick", action="store_true", help="the small sweep (driving_table_quick.toml: 160 episodes; with "
                                                         "--config NAME a shipped spec's NAME-quick variant, e.g. "
                                                         "--config two-humans --quick)")
    g.add_argument("--seeds", type=int, default=None, help="number of seeds per cell, >= 1 (default: the config's)")
    g.add_argument("--prediction", choices=("path", "set"), default=None,
                   help="what the contingency planners keep clear of: path (one predicted path per goal) or set "
                        "(the occupancy cover of every likely human); default: the config's (episode.prediction)")
    g.add_argument("--planners", default=None, metavar="A,B",
                   help="comma-separated planner names (default: the config's; see `contingency list planners`)")
    g.add_argument("--drivers", default=None, metavar="A,B",
                   help="comma-separated driver names (default: the config's; see `contingency list drivers`)")
    g.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config key, dotted, TOML value (e.g. levels.robot_speed.fast=4.0)")
    g.add_argument("--workers", type=int, default=None,
                   help="local worker processes, >= 0 (default: number of CPUs; 0 = inline)")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on this dask.distributed scheduler (e.g. tcp://host:8786) instead")
    g.add_argument("--store", type=path_arg, default=None, help="episode store (sqlite; default OUT/episodes.sqlite)")
    g.add_argument("--retry-failed", action="store_true", help="re-run episodes stored as failures")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE",
                   help="import this plug-in module first, here and in every worker (repeatable; the current "
                        "folder is searched), e.g. --import my_planner for ./my_planner.py")
    g.add_argument("--max-episodes", type=int, default=None, metavar="N",
                   help=f"refuse a sweep of more than N episodes (default {MAX_EPISODES:,}), checked before anything runs")
    g.add_argument("--episode-fn", default=None, metavar="MODULE:FUNCTION",
                   help="function that runs one episode (default: contingency.episode.run.run_episode)")


def spec_from_args(args: argparse.Namespace) -> SweepSpec:
    """The sweep spec named by parsed arguments, with their overrides applied."""
    if args.seeds is not None and args.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
    path = spec_path(args)
    overrides = list(args.overrides)
    pred = getattr(args, "prediction", None)
    if pred is not None:  # one prediction: the config's level restricted to it, or the episodes' field
        if "prediction" in load_spec(path, overrides).levels:
            overrides.append(f'levels.prediction={{{pred} = "{pred}"}}')
        else:
            overrides.append(f'episode.prediction="{pred}"')
    plugins = list(getattr(args, "imports", None) or [])
    if plugins:  # --import: the spec's imports too (worker processes import them before their episodes)
        known = list(load_spec(path, overrides).imports)
        overrides.append(f"imports={json.dumps(known + [m for m in plugins if m not in known])}")
    if args.seeds is not None:
        overrides.append(f"seeds={args.seeds}")
    for name in ("planners", "drivers"):
        value = getattr(args, name)
        if value is not None:
            items = [s.strip() for s in value.split(",") if s.strip()]
            overrides.append(f"{name}={json.dumps(items)}")
    return load_spec(path, overrides, max_episodes=getattr(args, "max_episodes", None))


def spec_path(args: argparse.Namespace) -> Path:
    """The spec file of ``--config`` / ``--quick``: with both and ``--config`` a shipped spec's name, its shipped
    ``NAME-quick`` variant (e.g. ``--config two-humans --quick``: two-humans-quick.toml); a file is itself."""
    if args.config is None:
        return default_config_path(args.quick)
    p = Path(args.config)
    if args.quick and not (p.exists() or p.suffix or len(p.parts) > 1):  # a shipped name (a file is itself)
        try:
            return config_path(f"{p}-quick")
        except ValueError:
            raise ValueError(f"--quick: the shipped spec {str(p)!r} has no quick variant ({p}-quick)") from None
    return _config(args.config)


def _config(path: Path) -> Path:
    """``--config``: a TOML file, or the name of a shipped spec (e.g. ``likely-humans``)."""
    p = Path(path)
    if p.exists() or p.suffix or len(p.parts) > 1:
        return p
    return config_path(str(p))


def default_out(args: argparse.Namespace, base: str | None = None) -> Path:
    """``results/<config name>`` (``base``, else the config file's stem), with a short hash of the
    command-line overrides appended when there are any (``--seeds``, ``--planners``, ``--drivers``,
    ``--set``, ``--import``, ``--episode-fn``): a variant never overwrites the plain table."""
    if base is None:
        base = Path(spec_path(args)).stem
    extra = {"seeds": args.seeds, "planners": args.planners, "drivers": args.drivers,
             "prediction": getattr(args, "prediction", None),
             "set": list(args.overrides) or None, "import": list(getattr(args, "imports", None) or []) or None,
             "episode_fn": args.episode_fn}
    extra = {k: v for k, v in extra.items() if v is not None}
    if not extra:
        return Path("results") / base
    digest = hashlib.sha256(json.dumps(extra, sort_keys=True).encode()).hexdigest()[:8]
    return Path("results") / f"{base}-{digest}"


def default_workers(args: argparse.Namespace) -> int:
    """``--workers`` or the CPU count."""
    if args.workers is not None:
        if not 0 <= args.workers <= MAX_WORKERS:
            raise ValueError(f"--workers must be in [0, {MAX_WORKERS}] (0 = inline), got {args.workers}")
        return args.workers
    return max(1, multiprocessing.cpu_count())


def sweep_command(args: argparse.Namespace, default_out: Path | None = None,
                  check_outputs: Callable[[], None] | None = None) -> tuple[SweepSpec, Path, SweepReport]:
    """Run/resume the sweep named by ``args``; returns (spec, store path, report).

    Everything is checked before anything is written: the spec, every episode (``check_sweep``), the
    workers, then ``check_outputs`` (the caller's output paths), then the store."""
    spec = spec_from_args(args)
    episodes = check_sweep(spec, episode_fn=args.episode_fn)
    default_workers(args)
    store_path = args.store
    if store_path is not None and (Path(store_path).exists() or Path(store_path).is_symlink()):
        with EpisodeStore(store_path, read_only=True):
            pass  # an existing file must be an episode store before anything is created
    elif store_path is not None:
        check_creatable(store_path, "--store")  # before the output folder is made
    if store_path is None:
        out = getattr(args, "out", None) or default_out or Path("results") / spec.name
        check_output_dir(out, "--out")
        store_path = Path(out) / "episodes.sqlite"
    if check_outputs is not None:
        check_outputs()
    with EpisodeStore(store_path) as store:
        report = run_sweep(spec, store, episode_fn=args.episode_fn, workers=default_workers(args),
                           scheduler=args.scheduler, progress=not args.no_progress,
                           retry_failed=args.retry_failed, checked=episodes)
    return spec, store_path, report


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m contingency.sweep``: run or resume a sweep and print a one-line JSON summary."""
    parser = argparse.ArgumentParser(prog="python -m contingency.sweep", description=main.__doc__,
                                     formatter_class=HelpFormatter)
    add_sweep_arguments(parser)
    parser.add_argument("--out", type=path_arg, default=None, help="folder of the default store")
    args = parser.parse_args(argv)
    try:
        _spec, store_path, report = sweep_command(args)
    except (ValueError, OSError, KeyboardInterrupt) as e:
        return cli_error(e)
    print(canonical_json({**report.to_dict(), "store": str(store_path)}))
    return 1 if report.failed else 0
