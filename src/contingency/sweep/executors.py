"""Where episodes run, behind one interface: ``executor.run(todo, record)`` runs every episode of
``todo`` and calls ``record(episode, result)`` in this (the parent) process as each one finishes.

``InlineExecutor`` (this process), ``PoolExecutor`` (a spawn-context process pool that survives dying
workers) and ``DaskExecutor`` (a dask.distributed cluster); :func:`make_executor` picks one. A signal
that ends the sweep (SIGINT, or SIGTERM via :func:`_raise_on_sigterm`) ends the pool's workers too.
"""
from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Protocol, Sequence

from contingency.sweep.store import STATUS_FAILED, STATUS_OK
from contingency.sweep.expand import Episode
from contingency.sweep.runners import EpisodeFn, execute_episode

__all__ = ["Executor", "InlineExecutor", "PoolExecutor", "DaskExecutor", "make_executor", "SweepInterrupted",
           "SCHEDULER_CONNECT_TIMEOUT_S"]

SCHEDULER_CONNECT_TIMEOUT_S = 5.0
"""How long ``--scheduler`` waits for a dask scheduler before it is an error (dask's own default: 30 s)."""
Result = tuple  # (status, record | None, error | None, elapsed_s), see execute_episode
Record = Callable[[Episode, Result], None]


class Executor(Protocol):
    """Runs episodes and reports each result to ``record`` (in the calling process) as it finishes."""

    def run(self, todo: Sequence[Episode], record: Record) -> None: ...


@dataclass
class InlineExecutor:
    """Every episode in this process, in order (``--workers 0``); the warm-ups first."""

    fn: EpisodeFn | str
    imports: Sequence[str] = ()
    warmup: tuple = (None, [])

    def run(self, todo: Sequence[Episode], record: Record) -> None:
        warm, warm_params = self.warmup
        _report_warm([execute_episode(warm, p, self.imports) for p in warm_params])
        for ep in todo:
            record(ep, execute_episode(self.fn, ep.params, self.imports))


@dataclass
class PoolExecutor:
    """A local process pool of ``workers`` processes (see :func:`_run_pool`)."""

    fn: EpisodeFn | str
    imports: Sequence[str] = ()
    workers: int = 1
    warmup: tuple = (None, [])

    def run(self, todo: Sequence[Episode], record: Record) -> None:
        _run_pool(self.fn, self.imports, todo, self.workers, record, self.warmup)


@dataclass
class DaskExecutor:
    """A dask.distributed cluster at ``scheduler`` (an address or a ``distributed.Client``)."""

    fn: EpisodeFn | str
    imports: Sequence[str] = ()
    scheduler: Any = None
    warmup: tuple = (None, [])

    def run(self, todo: Sequence[Episode], record: Record) -> None:
        _run_dask(self.fn, self.imports, todo, self.scheduler, record, self.warmup)


def make_executor(fn: EpisodeFn | str, imports: Sequence[str] = (), *, workers: int = 1, scheduler: Any = None,
                  warmup: tuple = (None, [])) -> Executor:
    """The executor for these options: a scheduler -> dask, ``workers == 0`` -> inline, else a pool."""
    if scheduler is not None:
        return DaskExecutor(fn, imports, scheduler, warmup)
    if workers == 0:
        return InlineExecutor(fn, imports, warmup)
    return PoolExecutor(fn, imports, workers, warmup)


class SweepInterrupted(KeyboardInterrupt):
    """SIGTERM (or SIGINT) reached the sweep's main process; its workers have been ended."""


def _raise_on_sigterm() -> Any:
    """In the main thread: make SIGTERM raise :class:`SweepInterrupted` (so that the worker processes
    are ended on the way out); returns the previous handler (``None`` outside the main thread)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise SweepInterrupted(f"signal {signum}")

    return signal.signal(signal.SIGTERM, handler)


def _restore_sigterm(old: Any) -> None:
    import signal

    if old is not None:
        signal.signal(signal.SIGTERM, old)


def _end_workers(pool: cf.ProcessPoolExecutor) -> None:
    """Terminate (then kill) a process pool's workers and shut it down without waiting for them."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    deadline = time.monotonic() + 5.0
    for proc in procs:
        proc.join(timeout=max(0.0, deadline - time.monotonic()))
        if proc.is_alive():
            proc.kill()
            proc.join(timeout=1.0)
    pool.shutdown(wait=False, cancel_futures=True)


def _report_warm(results: Iterable[tuple[str, dict | None, str | None, float]]) -> None:
    for status, _rec, err, _elapsed in results:
        if status != STATUS_OK:
            print(f"warning: warm-up failed: {(err or '').splitlines()[0]}", file=sys.stderr)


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
        except BaseException:  # SIGINT/SIGTERM or an error in the parent: never leave workers behind
            _end_workers(pool)
            raise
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
        client = Client(scheduler, timeout=SCHEDULER_CONNECT_TIMEOUT_S) if own else scheduler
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
