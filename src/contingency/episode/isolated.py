"""One episode in a child process (:func:`run_episode_isolated`): what ``contingency run --import`` uses.

A plug-in runs arbitrary code inside the episode. An exception, ``SystemExit`` included, is caught in
process; but ``os._exit()``, a crash in a C extension or an out-of-memory kill end the process that runs
the episode with no Python frame left to report it (``contingency run`` would exit with the plug-in's
status and print nothing). So with plug-ins the episode runs in a spawned child process (as the sweeps'
process pools do): whatever ends the child, the parent is left to say so in one line.
"""
from __future__ import annotations

import multiprocessing
import pickle
import sys
from typing import Any, Sequence

from contingency import interrupts
from contingency.episode.config import EpisodeConfig
from contingency.episode.run import run_episode
from contingency.episode.setup import check_planner
from contingency.sweep.runners import import_modules

__all__ = ["EpisodeProcessDied", "run_episode_isolated"]

_POLL_S = 0.2


class EpisodeProcessDied(RuntimeError):
    """The child process ended before it returned the episode's outcome (``exitcode``: its exit status,
    negative = killed by that signal)."""

    def __init__(self, exitcode: int | None) -> None:
        self.exitcode = exitcode
        how = f"was killed by signal {-exitcode}" if exitcode is not None and exitcode < 0 \
            else f"ended with exit status {exitcode}"
        super().__init__(f"the episode's process {how} before the episode finished (a plug-in called "
                         "os._exit() or crashed); nothing was recorded")


def _child(conn: Any, cfg: EpisodeConfig, video: str | None, imports: Sequence[str], quiet_stdout: bool) -> None:
    """In the child: import the plug-ins, check the planner (its factory is built here, once), run the
    episode, send ("ok", record) or ("raise", exception)."""
    if quiet_stdout:  # the parent prints the JSON record on stdout: what the plug-ins print goes to stderr
        sys.stdout = sys.stderr
    try:
        with interrupts.handling():
            import_modules(imports)
            check_planner(cfg)
            rec = run_episode(cfg, video=video)
            interrupts.check()
        outcome: tuple = ("ok", rec)
    except BaseException as exc:  # noqa: BLE001 - every outcome goes back to the parent, which decides
        outcome = ("raise", exc)
    try:
        payload = pickle.dumps(outcome)
    except Exception:  # noqa: BLE001 - an exception that does not pickle: its type and message do
        exc = outcome[1]
        payload = pickle.dumps(("raise", RuntimeError(f"{type(exc).__name__}: {exc}")))
    conn.send_bytes(payload)
    conn.close()


def run_episode_isolated(cfg: EpisodeConfig, video: str | None = None, imports: Sequence[str] = (),
                         quiet_stdout: bool = False) -> Any:
    """Run ``cfg``'s episode in a spawned child process that first imports ``imports`` and checks the
    planner (:func:`~contingency.episode.setup.check_planner`, ValueError); return its
    :class:`~contingency.episode.record.EpisodeRecord`. ``quiet_stdout``: the child's stdout goes to stderr.

    An exception of the episode is raised here as it was raised there (``SystemExit`` and
    ``KeyboardInterrupt`` included); a child that ends without an outcome raises
    :class:`EpisodeProcessDied`. An interrupt of this process ends the child.
    """
    ctx = multiprocessing.get_context("spawn")
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(send, cfg, video, list(imports), quiet_stdout), name="contingency-episode")
    proc.start()
    send.close()
    try:
        while True:
            if recv.poll(_POLL_S):
                try:
                    status, value = pickle.loads(recv.recv_bytes())
                except EOFError:  # the child closed the pipe without a word: it died
                    proc.join()
                    raise EpisodeProcessDied(proc.exitcode) from None
                proc.join()
                if status == "ok":
                    return value
                raise value
            if not proc.is_alive():
                if recv.poll(0):
                    continue
                proc.join()
                raise EpisodeProcessDied(proc.exitcode)
    finally:
        recv.close()
        if proc.is_alive():
            proc.terminate()
            proc.join(5.0)
            if proc.is_alive():
                proc.kill()
                proc.join()
