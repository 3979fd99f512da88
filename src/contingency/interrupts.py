"""Interrupts (SIGINT, SIGTERM) are never results.

CasADi/Ipopt catch a ``KeyboardInterrupt`` raised while they iterate and hand back something else: a
``SystemError: ... returned a result with an exception set``, the return status
``User_Requested_Stop``, or nothing at all (the interrupt swallowed). Without care such a solve is
recorded as a planner failure and the episode (and the sweep) goes on. So the signal handler installed
by :func:`handling` first sets a process-wide flag, then raises :class:`Interrupted`; every place that
turns an exception or a fallback into data (the episode loop, :func:`contingency.sweep.execute_episode`)
asks :func:`check` first, and an interrupted episode is never stored.

Once an interrupt has arrived, CasADi's own ``WARNING(...)`` lines about the stopped Ipopt solve are
dropped from ``sys.stderr`` (the command prints one line of its own).
"""
from __future__ import annotations

import signal
import sys
import threading
from contextlib import contextmanager
from typing import Iterator

__all__ = ["Interrupted", "INTERRUPT_EXIT", "handling", "requested", "check", "clear", "note",
           "is_interrupt", "IPOPT_INTERRUPT_STATUS"]

INTERRUPT_EXIT = 130
"""Exit status of a command ended by SIGINT/SIGTERM (128 + SIGINT, the shell's convention)."""
IPOPT_INTERRUPT_STATUS = "User_Requested_Stop"
"""Ipopt's return status when CasADi stopped it for a pending interrupt."""

_flag: list[int] = []  # the signal numbers received since the last clear()


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM reached this process (``signum``); the work in progress is abandoned."""

    def __init__(self, signum: int | None = None, message: str | None = None) -> None:
        self.signum = signum
        super().__init__(message or (f"signal {signum}" if signum is not None else "interrupted"))

    def __reduce__(self):
        return (type(self), (self.signum, str(self)))


def note(signum: int) -> None:
    """Record that ``signum`` arrived (what the handler does before it raises)."""
    _flag.append(int(signum))
    _quiet_casadi()


def requested() -> int | None:
    """The first interrupting signal received since :func:`clear` (None if none)."""
    return _flag[0] if _flag else None


def clear() -> None:
    """Forget received interrupts (at the start of a run)."""
    _flag.clear()


def check() -> None:
    """Raise :class:`Interrupted` if an interrupt arrived (even if a library swallowed it)."""
    if _flag:
        raise Interrupted(_flag[0])


def is_interrupt(exc: BaseException | None = None, status: str | None = None) -> bool:
    """Whether ``exc`` (or a solver return ``status``) is an interrupt in disguise: the flag is set, or
    ``exc`` is a ``KeyboardInterrupt`` or was caused by one (CasADi's ``SystemError``) while none of this
    module's handlers is installed (with one installed, only :class:`Interrupted` is: a plug-in that raises
    ``KeyboardInterrupt`` itself fails its episode), or ``status`` is Ipopt's ``User_Requested_Stop``."""
    if _flag or status == IPOPT_INTERRUPT_STATUS:
        return True
    seen = 0
    while exc is not None and seen < 16:
        if isinstance(exc, KeyboardInterrupt):
            # with one of our handlers installed a real signal sets the flag before anything is raised: a
            # bare KeyboardInterrupt then came from a plug-in's code (an episode failure, not the user's)
            return isinstance(exc, Interrupted) or not _handlers_installed()
        exc = exc.__cause__ or exc.__context__
        seen += 1
    return False


def _handlers_installed() -> bool:
    try:
        return signal.getsignal(signal.SIGINT) in (_handler, worker_handler)
    except (ValueError, TypeError):  # pragma: no cover - no signal support here
        return False


def _handler(signum, frame):  # noqa: ARG001 - the signal module's signature
    note(signum)
    raise Interrupted(signum)


_running: list[int] = [0]  # > 0 while this process runs an episode (see running())


def worker_handler(signum, frame):  # noqa: ARG001
    """A pool worker's SIGINT handler: note it; raise only inside an episode (an idle worker keeps its
    loop, and refuses its next episode through :func:`check`)."""
    note(signum)
    if _running[0]:
        raise Interrupted(signum)


@contextmanager
def running() -> Iterator[None]:
    """Mark the block as running an episode (for :func:`worker_handler`)."""
    _running[0] += 1
    try:
        yield
    finally:
        _running[0] -= 1


@contextmanager
def handling(signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[None]:
    """Within the block (main thread only; elsewhere a no-op): ``signals`` set the flag and raise
    :class:`Interrupted`; the flag is cleared on entry and on exit (no stale interrupt outlives the
    run), the previous handlers and ``sys.stderr`` are restored on exit."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    clear()
    old = {s: signal.signal(s, _handler) for s in signals}
    stderr = sys.stderr
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        clear()
        if isinstance(sys.stderr, _DropCasadiInterruptWarnings):
            sys.stderr.flush()
            sys.stderr = stderr


class _DropCasadiInterruptWarnings:
    """A ``sys.stderr`` wrapper that drops CasADi's ``WARNING("KeyboardInterruptException")`` lines."""

    def __init__(self, stream) -> None:
        self._stream = stream
        self._line = ""

    @staticmethod
    def _casadi(line: str) -> bool:
        return "KeyboardInterruptException" in line or ("CasADi" in line and "WARNING(" in line)

    def write(self, s: str) -> int:  # CasADi writes a warning in pieces: filter whole lines
        self._line += s
        while "\n" in self._line:
            line, self._line = self._line.split("\n", 1)
            if not self._casadi(line):
                self._stream.write(line + "\n")
        return len(s)

    def flush(self) -> None:
        if self._line and not self._casadi(self._line) and not self._line.startswith("CasADi"):
            self._stream.write(self._line)
            self._line = ""
        self._stream.flush()

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


def _quiet_casadi() -> None:
    if not isinstance(sys.stderr, _DropCasadiInterruptWarnings) and sys.stderr is not None:
        sys.stderr = _DropCasadiInterruptWarnings(sys.stderr)
