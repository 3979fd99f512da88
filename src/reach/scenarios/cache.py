"""The on-disk cache of Q tables and solutions: where it lives and how an entry is written atomically."""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_dir", "publish", "unique_tmp"]


def publish(solution, path: Path) -> None:
    """Write ``solution`` (anything with ``save(path)``) to the cache entry ``path`` atomically: into a
    temporary file of this process and thread, then ``os.replace`` (readers never see a partial file)."""
    tmp = unique_tmp(path)
    solution.save(tmp)
    os.replace(tmp, path)


def unique_tmp(path: Path) -> Path:
    """A temporary name beside ``path`` that no other process or thread uses (processes that compute the
    same cache entry at once each write their own file; ``os.replace`` then publishes one atomically)."""
    import threading

    return path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")


def cache_dir() -> Path:
    """On-disk cache of Q tables and value functions (``$REACH_CACHE_DIR`` or ``~/.cache/reach``)."""
    d = Path(os.environ.get("REACH_CACHE_DIR", Path.home() / ".cache" / "reach"))
    d.mkdir(parents=True, exist_ok=True)
    return d
