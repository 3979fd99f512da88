"""Output paths checked before any work starts: a folder to write into, or one file to write.

An output that cannot be written (a path below ``/proc``, an existing file where a folder is wanted,
a folder without write permission) is a ValueError naming the flag, raised *before* an episode or a
sweep runs, instead of an ``OSError`` traceback after it.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from reach.cli import check_output_dir, finite_or_none, probe_writable

from contingency.interrupts import INTERRUPT_EXIT

__all__ = ["check_output_dir", "check_output_file", "save_figure", "cli_error", "strict_json", "path_arg", "check_creatable"]


def path_arg(text: str) -> Path:
    """argparse ``type=`` of a path flag: an empty string is an error (``Path("")`` would silently
    name the current folder)."""
    if not str(text).strip():
        raise argparse.ArgumentTypeError("must name a path, got an empty string")
    return Path(text)


JSON_STREAM = None  # where print_json writes (the CLI's real stdout while plug-ins' prints go to stderr)


def print_json(obj: Any) -> None:
    """Print ``obj`` as strict JSON to the CLI's stdout (:data:`JSON_STREAM`, else ``sys.stdout``)."""
    stream = JSON_STREAM if JSON_STREAM is not None else sys.stdout
    print(strict_json(obj), file=stream, flush=True)


def strict_json(obj: Any, **kw: Any) -> str:
    """Strict JSON (RFC 8259) of ``obj``: NaN and infinities (a stored record may hold one) are written
    as ``null``, never as the invalid tokens ``NaN``/``Infinity``."""
    return json.dumps(finite_or_none(obj), allow_nan=False, **kw)


def check_creatable(path: str | os.PathLike, flag: str) -> Path:
    """Make sure the file ``path`` exists or can be created (its nearest existing folder is writable;
    missing folders would be made); creates nothing. ValueError naming ``flag``."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{flag} {path}: is a folder, expected a file name")
    if path.exists():
        return path
    folder = path.parent if str(path.parent) else Path(".")
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise ValueError(f"{flag} {path}: {folder} is not a folder")
    probe_writable(folder, flag, path)
    return path


def check_output_file(path: str | os.PathLike, flag: str) -> Path:
    """Make sure the file ``path`` can be written (its folder exists and is writable, and it is not a
    folder itself); creates nothing. ValueError naming ``flag``."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{flag} {path}: is a folder, expected a file name")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"{flag} {path}: the folder {parent} does not exist")
    probe_writable(parent, flag, path)
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file beside it and a rename: a write that fails (a full
    disk, ``ulimit -f``) leaves the previous file as it was, never a truncated one."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:  # a full disk or ulimit -f says "File too large" without a file name: name it
        tmp.unlink(missing_ok=True)
        raise _named(exc, path) from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def _named(exc: OSError, path: Path) -> OSError:
    """``exc`` with ``path`` as its file name where it has none (same errno and message)."""
    if exc.filename:
        return exc
    return OSError(exc.errno, exc.strerror or str(exc), str(path))


def save_figure(fig, path: str | os.PathLike, dpi: int = 120) -> Path:
    """``fig.tight_layout()``, write it to ``path`` (PNG; parent folders created; through a temporary file
    and a rename, as :func:`atomic_write_text`) and close it."""
    import matplotlib.pyplot as plt  # late: a heavy library, loaded only when a figure is drawn

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        fig.savefig(tmp, dpi=dpi)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise _named(exc, path) from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        plt.close(fig)
    return path


def os_error_line(exc: OSError, what: str = "writing the outputs") -> str:
    """``error: FILE: message``, or ``error: message (while WHAT)`` where the error names no file."""
    msg = exc.strerror or str(exc) or type(exc).__name__
    return f"error: {exc.filename}: {msg}" if exc.filename else f"error: {msg} (while {what})"


def cli_error(exc: BaseException) -> int:
    """Print the one-line message of a CLI failure to stderr and return its exit status: bad input
    (ValueError) and unwritable outputs (OSError) 2, an interrupted sweep (KeyboardInterrupt) 130."""
    if isinstance(exc, KeyboardInterrupt):
        msg = str(exc) if str(exc).startswith("interrupted;") else "interrupted; run again to resume"
        print(msg, file=sys.stderr)
        return INTERRUPT_EXIT
    if isinstance(exc, OSError):
        print(os_error_line(exc), file=sys.stderr)
        return 2
    print(f"error: {exc}", file=sys.stderr)
    return 2
