"""The sweep's command-line arguments (shared with ``contingency table``) and ``python -m contingency.sweep``."""
from __future__ import annotations

import argparse
import json
import multiprocessing
from pathlib import Path
from typing import Callable, Sequence

from contingency.report.outputs import check_output_dir
from contingency.sweep.store import EpisodeStore, canonical_json
from contingency.sweep.expand import check_sweep
from contingency.sweep.run import SweepReport, run_sweep
from contingency.sweep.spec import SweepSpec, default_config_path, load_spec
from contingency.report.outputs import cli_error

__all__ = ["add_sweep_arguments", "spec_from_args", "default_workers", "sweep_command", "main"]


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


def sweep_command(args: argparse.Namespace, default_out: Path | None = None,
                  check_outputs: Callable[[], None] | None = None) -> tuple[SweepSpec, Path, SweepReport]:
    """Run/resume the sweep named by ``args``; returns (spec, store path, report).

    Everything is checked before anything is written: the spec, every episode (``check_sweep``), the
    workers, then ``check_outputs`` (the caller's output paths), then the store."""
    spec = spec_from_args(args)
    check_sweep(spec, episode_fn=args.episode_fn)
    default_workers(args)
    store_path = args.store
    if store_path is not None and (Path(store_path).exists() or Path(store_path).is_symlink()):
        with EpisodeStore(store_path, read_only=True):
            pass  # an existing file must be an episode store before anything is created
    if store_path is None:
        out = getattr(args, "out", None) or default_out or Path("results") / spec.name
        check_output_dir(out, "--out")
        store_path = Path(out) / "episodes.sqlite"
    if check_outputs is not None:
        check_outputs()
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
    except (ValueError, OSError, KeyboardInterrupt) as e:
        return cli_error(e)
    print(canonical_json({**report.to_dict(), "store": str(store_path)}))
    return 0
