"""A writable cache folder for numba's compiled kernels, chosen before any kernel is compiled.

numba caches a ``cache=True`` kernel beside its source (``__pycache__``), else in the user's cache folder;
where neither is writable (a shared or read-only install, a container run as another user with no home)
every import would fail with "cannot cache function ... no locator available". So, unless
``$NUMBA_CACHE_DIR`` is set, a package whose source folder is not writable gets
``$XDG_CACHE_HOME/reach-contingency/numba`` (default ``~/.cache/...``), else a folder under the system's
temporary folder; where none is writable numba's own rules apply.
"""
from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path
from typing import Callable, Optional

__all__ = ["choose_numba_cache"]


def _writable(folder: Path) -> bool:
    """Whether a file can be created in ``folder`` (created if missing); a probe, since ``os.access``
    answers yes to root even on a read-only mount."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
        return True
    except OSError:
        return False


def choose_numba_cache(source: Optional[Path] = None, writable: Callable[[Path], bool] = _writable) -> Optional[str]:
    """Set ``$NUMBA_CACHE_DIR`` (and numba's config, if numba is already imported) where the kernels' source
    folder ``source`` (default: this package's) cannot hold numba's cache; returns the folder chosen, or
    None where numba's default (beside the source) works or the user set ``$NUMBA_CACHE_DIR``."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    source = Path(__file__).resolve().parent if source is None else Path(source)
    if writable(source / "__pycache__"):
        return None
    base = os.environ.get("XDG_CACHE_HOME") or (str(Path.home() / ".cache") if os.environ.get("HOME") else "")
    candidates = ([Path(base) / "reach-contingency" / "numba"] if base else []) + \
        [Path(tempfile.gettempdir()) / f"reach-contingency-numba-{os.getuid() if hasattr(os, 'getuid') else 0}"]
    for c in candidates:
        if writable(c):
            os.environ["NUMBA_CACHE_DIR"] = str(c)
            numba = sys.modules.get("numba")
            if numba is not None:  # numba read its config already: tell it too
                numba.config.CACHE_DIR = str(c)
            return str(c)
    return None
