"""Where episodes run, behind one interface: ``executor.run(todo, record)`` runs every episode of
``todo`` and calls ``record(episode, result)`` in this (the parent) process as each one finishes.

``InlineExecutor`` (this process), ``PoolExecutor`` (a spawn-context process pool that survives dying
workers) and ``DaskExecutor`` (a dask.distributed cluster); :func:`make_executor` picks one. A signal
that ends the sweep (SIGINT or SIGTERM, see :mod:`contingency.interrupts`) ends the pool's workers too, and
the workers end by themselves when the main process dies (SIGKILL included).
"""
from __future__ import annotations

import concurrent.futures as cf
import ctypes
import importlib
import importlib.util
import logging
import multiprocessing
import os
import site
import sys
import tempfile
import time
import zipfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
import signal
import threading
from typing import Any, Callable, Iterable, Iterator, Protocol, Sequence

from contingency import interrupts
from contingency.interrupts import Interrupted
from contingency.sweep.store import STATUS_FAILED, STATUS_OK
from contingency.sweep.expand import Episode
from contingency.sweep.runners import EpisodeFn, execute_episode

__all__ = ["Executor", "InlineExecutor", "PoolExecutor", "DaskExecutor", "make_executor", "SweepInterrupted",
           "SCHEDULER_CONNECT_TIMEOUT_S", "WORKER_WAIT_S", "ship_plugins"]

SCHEDULER_CONNECT_TIMEOUT_S = 5.0
"""How long ``--scheduler`` waits for a dask scheduler before it is an error (dask's own default: 30 s)."""
WORKER_WAIT_S = 60.0
"""How long ``--scheduler`` waits for the scheduler's first worker before it is an error."""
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


class SweepInterrupted(Interrupted):
    """SIGINT/SIGTERM ended the sweep (its workers have been ended, the running episodes dropped);
    ``stored``: how many of the sweep's episodes are in the store, ``total``: the sweep's size."""

    def __init__(self, signum: int | None = None, stored: int | None = None, total: int | None = None) -> None:
        self.stored, self.total = stored, total
        n = "?" if stored is None else str(stored)
        super().__init__(signum, f"interrupted; {n} episodes stored, run again to resume")

    def __reduce__(self):
        return (SweepInterrupted, (self.signum, self.stored, self.total))


PARENT_POLL_S = 0.25
"""How often a pool worker checks that the sweep's main process is still alive (s)."""


def _worker_init(parent_pid: int) -> None:
    """In each pool worker: die with the sweep's main process (``PR_SET_PDEATHSIG`` on Linux, and a
    thread polling the parent id everywhere: a SIGKILLed sweep leaves no orphans), and turn SIGINT into
    an interrupt that CasADi cannot swallow (:mod:`contingency.interrupts`). SIGTERM keeps its default
    (the worker dies; the pool retries its episode)."""

    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(PARENT_POLL_S)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="parent-death-watch", daemon=True).start()
    signal.signal(signal.SIGINT, interrupts.worker_handler)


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
        pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                      initargs=(os.getpid(),))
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
                    try:
                        fut = pool.submit(execute_episode, fn, ep.params, imports)
                    except cf.process.BrokenProcessPool:  # the pool broke before it ran: still a suspect
                        suspects.append(ep)
                        broken = True
                        break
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
                    try:
                        in_flight[pool.submit(execute_episode, fn, ep.params, imports)] = ep
                    except cf.process.BrokenProcessPool:  # a worker died since the last wait: ep never ran
                        queue.append(ep)
                        broken = True
                        break
                if broken:  # the episodes in flight are the suspects (one of them killed its worker)
                    suspects.extend(in_flight.values())
                    break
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


def _plugin_file(name: str) -> str | None:
    """The local file of plug-in module ``name`` to send to dask workers: a module beside the user (the current
    folder or a folder on sys.path that is not an installed location), zipped if it is a package; None for
    an installed module (the workers have it, or the import check below says they do not)."""
    spec = importlib.util.find_spec(name.split(".")[0])
    if spec is None or not spec.origin or spec.origin in ("built-in", "frozen"):
        return None
    origin = Path(spec.origin).resolve()
    installed = [Path(p).resolve() for p in (site.getsitepackages() + [site.getusersitepackages()])]
    if any(parent in installed for parent in origin.parents):
        return None
    if origin.name != "__init__.py":
        return str(origin)
    pkg = origin.parent
    out = Path(tempfile.mkdtemp(prefix="contingency-plugin-")) / f"{pkg.name}.zip"
    with zipfile.ZipFile(out, "w") as z:
        for f in pkg.rglob("*.py"):
            z.write(f, f.relative_to(pkg.parent))
    return str(out)


def ship_plugins(client: Any, imports: Sequence[str], where: str) -> None:
    """Before the first episode on a dask cluster: wait for a worker (at most :data:`WORKER_WAIT_S`, saying so),
    send every plug-in module of ``imports`` that lives beside the user to the workers
    (``Client.upload_file``: also to workers that join later), and check that every worker imports each;
    ValueError (one line naming the module or the scheduler) otherwise."""
    if not client.scheduler_info().get("workers"):
        print(f"--scheduler {where}: waiting up to {WORKER_WAIT_S:.0f} s for a dask worker", file=sys.stderr)
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except (TimeoutError, OSError) as e:
            raise ValueError(f"--scheduler {where}: no dask worker joined within {WORKER_WAIT_S:.0f} s "
                             f"(start one: dask worker {where}) ({type(e).__name__})") from None
    for name in imports:
        path = _plugin_file(name)
        if path is not None:
            client.upload_file(path)
        try:
            client.run(importlib.import_module, name)
        except Exception as e:  # noqa: BLE001 - any worker that cannot import it
            raise ValueError(f"--import {name}: a dask worker of {where} cannot import it "
                             f"({type(e).__name__}: {e})") from None


@contextmanager
def _quiet_dask() -> Iterator[None]:
    """distributed's own log lines (reconnect attempts, tracebacks of a lost scheduler) are kept from
    stderr while a sweep uses the cluster: the sweep reports what happened in one line of its own."""
    names = ["distributed"] + [n for n in list(logging.root.manager.loggerDict) if n.startswith("distributed.")]
    saved = {n: logging.getLogger(n).level for n in names}  # distributed's config sets child levels explicitly
    for n in names:
        logging.getLogger(n).setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for n, level in saved.items():
            logging.getLogger(n).setLevel(level)


_GONE = {"CancelledError", "FutureCancelledError", "CommClosedError", "StreamClosedError"}


def _cluster_gone(exc: BaseException, client: Any) -> bool:
    """Whether ``exc`` (a future's error) says the cluster itself is gone (the scheduler killed, the
    connection closed): an infrastructure failure, not an episode's result."""
    seen = 0
    e: BaseException | None = exc
    while e is not None and seen < 8:
        if type(e).__name__ in _GONE:
            return True
        e = e.__cause__ or e.__context__
        seen += 1
    return getattr(client, "status", "running") not in ("running", "newly-created", "connecting")


def connect_scheduler(address: str) -> Any:
    """A ``distributed.Client`` of the scheduler at ``address``; ValueError naming the address where nothing
    answers, the address is malformed, or what answers does not speak dask's protocol within
    twice :data:`SCHEDULER_CONNECT_TIMEOUT_S` (a server that accepts the connection and
    stays silent made ``Client`` wait forever, so it is built in a thread that is given up)."""
    from distributed import Client

    limit = 2.0 * SCHEDULER_CONNECT_TIMEOUT_S
    box: dict = {}

    def make() -> None:
        try:
            box["client"] = Client(address, timeout=SCHEDULER_CONNECT_TIMEOUT_S)
        except BaseException as e:  # noqa: BLE001 - reported below, in the caller's thread
            box["error"] = e

    th = threading.Thread(target=make, name="dask-connect", daemon=True)
    th.start()
    th.join(limit)
    if th.is_alive():
        raise ValueError(f"--scheduler {address!r}: no dask scheduler answered within {limit:.0f} s (something "
                         f"accepts connections there but does not speak dask's protocol)")
    err = box.get("error")
    if err is not None:
        if isinstance(err, KeyboardInterrupt):
            raise err
        raise ValueError(f"--scheduler {address!r}: cannot connect to a dask scheduler there "
                         f"({type(err).__name__}: {err})") from None
    return box["client"]


def _run_dask(fn: EpisodeFn | str, imports: Sequence[str], todo: Sequence[Episode], scheduler: Any,
              record: Callable[[Episode, tuple], None], warmup: tuple = (None, [])) -> None:
    """Submit every episode to a dask.distributed cluster; store results as they complete."""
    from distributed import Client  # late: dask is heavy and only needed with --scheduler

    own = not isinstance(scheduler, Client)
    with _quiet_dask():
        client = connect_scheduler(scheduler) if own else scheduler
        _submit_all(client, own, fn, imports, todo, scheduler, record, warmup)


def _submit_all(client: Any, own: bool, fn: EpisodeFn | str, imports: Sequence[str], todo: Sequence[Episode],
                scheduler: Any, record: Callable[[Episode, tuple], None], warmup: tuple) -> None:
    from distributed import as_completed

    try:
        ship_plugins(client, imports, str(scheduler))
        warm, warm_params = warmup
        if warm is not None and warm_params:
            wf = [client.submit(execute_episode, warm, p, imports, pure=False) for p in warm_params]
            _report_warm(_pool_results(wf))
        futures = {client.submit(execute_episode, fn, ep.params, imports, pure=False): ep for ep in todo}
        try:
            for fut in as_completed(futures):
                ep = futures[fut]
                try:
                    result = fut.result()
                except KeyboardInterrupt:  # a worker was interrupted: an interrupt, not a result
                    raise
                except BaseException as e:  # noqa: BLE001 - a killed worker is a failed episode, not a dead sweep
                    if _cluster_gone(e, client):  # the scheduler went away: no episode's result, nothing stored
                        raise ValueError(f"--scheduler {scheduler}: the dask scheduler went away "
                                         f"({type(e).__name__}); the finished episodes are stored, a rerun "
                                         f"runs the rest") from None
                    if not isinstance(e, Exception):
                        raise
                    result = (STATUS_FAILED, None, f"{type(e).__name__} on the cluster: {e}", 0.0)
                record(ep, result)
                fut.release()
        except BaseException:  # interrupted: nothing more runs on the cluster for this sweep
            try:
                client.cancel(list(futures))
            except Exception:  # noqa: BLE001 - best effort on the way out
                pass
            raise
    finally:
        if own:
            client.close()
