"""``run_sweep``: run (or resume) a sweep into an episode store: check everything, skip what is stored,
warm up the analyses, hand the rest to an executor, store each result as it arrives."""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

from contingency.sweep.store import STATUS_FAILED, EpisodeStore, canonical_json, code_version
from contingency.sweep.executors import _raise_on_sigterm, _restore_sigterm, make_executor
from contingency.sweep.expand import Episode, check_sweep
from contingency.sweep.runners import DEFAULT_EPISODE_FN, DEFAULT_WARMUP_FN, EpisodeFn, resolve_episode_fn
from contingency.sweep.spec import SweepSpec

__all__ = ["SweepReport", "run_sweep"]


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
    fn, identity = resolve_episode_fn(episode_fn)
    if warmup_fn is None and identity == DEFAULT_EPISODE_FN:
        warmup_fn = DEFAULT_WARMUP_FN
    warm = resolve_episode_fn(warmup_fn)[0] if warmup_fn is not None else None
    episodes = check_sweep(spec, episode_fn=episode_fn, known_planners=known_planners,
                           known_drivers=known_drivers, known_fields=known_fields)
    store.lock()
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
    executor = make_executor(fn, spec.imports, workers=workers, scheduler=scheduler, warmup=(warm, warm_params))
    old_term = _raise_on_sigterm()
    try:
        if todo:
            executor.run(todo, record)
    finally:
        _restore_sigterm(old_term)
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


def _progress(name: str, total: int, initial: int, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc=name, unit="ep", disable=not enabled,
                file=sys.stderr, dynamic_ncols=True, smoothing=0.1)
