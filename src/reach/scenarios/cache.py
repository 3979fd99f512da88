"""The on-disk cache of Q tables and solutions: where it lives, how an entry is written atomically, and
what is in it (``reach cache info|clear``: only files this project writes are listed or removed)."""
from __future__ import annotations

import hashlib
import json
import os
import re
import zipfile
from pathlib import Path

import numpy as np

__all__ = ["cache_dir", "publish", "unique_tmp", "q_table_checksum", "KINDS", "cache_folder", "cache_entries", "cache_info", "clear_cache"]


def q_table_checksum(q: np.ndarray) -> str:
    """SHA-256 (hex) of a Q table's dtype, shape and bytes (C order)."""
    q = np.ascontiguousarray(q)
    h = hashlib.sha256(f"{q.dtype.str}{q.shape}".encode())
    h.update(q.tobytes())
    return h.hexdigest()


def publish(solution, path: Path) -> None:
    """Write ``solution`` (anything with ``save(path)``) to the cache entry ``path`` atomically: into a
    temporary file of this process and thread, then ``os.replace`` (readers never see a partial file)."""
    tmp = unique_tmp(path)
    try:
        solution.save(tmp)
        os.replace(tmp, path)
    except BaseException:  # an interrupt or a full disk: no partial file stays behind
        tmp.unlink(missing_ok=True)
        raise


def unique_tmp(path: Path) -> Path:
    """A temporary name beside ``path`` that no other process or thread uses (processes that compute the
    same cache entry at once each write their own file; ``os.replace`` then publishes one atomically)."""
    import threading

    return path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")


def _env_folder() -> Path | None:
    """``$REACH_CACHE_DIR`` (``~`` expanded), None when unset; an empty value is an error (it would name the
    current folder: ``reach cache clear`` there would look at the user's own files)."""
    env = os.environ.get("REACH_CACHE_DIR")
    if env is None:
        return None
    if not env.strip():
        raise ValueError("REACH_CACHE_DIR is set but empty; unset it (default ~/.cache/reach) or name a folder")
    return Path(env).expanduser()


def cache_dir() -> Path:
    """On-disk cache of Q tables and value functions (``$REACH_CACHE_DIR`` or ``~/.cache/reach``); an
    empty ``$REACH_CACHE_DIR`` is an error (it would name the current folder)."""
    env = _env_folder()
    d = env if env is not None else Path.home() / ".cache" / "reach"
    if d.exists() and not d.is_dir():
        raise ValueError(f"REACH_CACHE_DIR {d}: exists and is not a folder")
    d.mkdir(parents=True, exist_ok=True)
    return d

#: Entry kinds: file-name prefix -> description. ``tmp``: partial files left by a killed writer.
KINDS: dict[str, str] = {
    "Q": "human-model Q tables (value iteration), intersection-Q-*.npz (older: .npy)",
    "V": "grid value functions, one per goal, intersection-V-*.npz",
    "H": "belief-free margin values (solve_margin), intersection-H-*.npz",
    "hit": "first-hit / arrival maps of the three-goal solve, intersection-hit-*.npz",
    "T": "per-cell tables of admissible controls (occupancy covers), intersection-T-*.npz",
    "tmp": "partial files of an interrupted write, intersection-*.tmp",
}


def cache_folder() -> Path:
    """The cache folder (not created); ValueError where ``$REACH_CACHE_DIR`` is empty or names a file."""
    env = _env_folder()
    d = env if env is not None else Path.home() / ".cache" / "reach"
    if d.exists() and not d.is_dir():
        raise ValueError(f"REACH_CACHE_DIR {d}: exists and is not a folder")
    return d


def _kind(name: str) -> str | None:
    if not name.startswith("intersection-"):
        return None
    if name.endswith(".tmp"):
        return "tmp"
    for kind, exts in (("Q", (".npz", ".npy")), ("V", (".npz",)), ("H", (".npz",)), ("hit", (".npz",)), ("T", (".npz",))):
        if name.startswith(f"intersection-{kind}-") and name.endswith(exts):
            return kind
    return None


_TMP = re.compile(r"^intersection-.+\.(npz|npy)\.\d+\.\d+\.tmp$")  # unique_tmp's names


def _ours(path: Path, kind: str) -> bool:
    """Whether ``path`` is provably a file this project wrote: a regular file (no FIFO, no symlink) whose
    ``.npz`` holds the ``meta`` record every entry is written with (a JSON object with ``config_hash``), a
    ``.npy`` array of floats (older Q tables), or a partial file with :func:`unique_tmp`'s name."""
    if path.is_symlink() or not path.is_file():
        return False
    if kind == "tmp":
        return bool(_TMP.match(path.name))
    try:
        if path.suffix == ".npy":
            with open(path, "rb") as fh:
                return fh.read(6) == b"\x93NUMPY"
        with zipfile.ZipFile(path) as z:
            if "meta.npy" not in z.namelist():
                return False
            with z.open("meta.npy") as fh:
                meta = json.loads(str(np.lib.format.read_array(fh, allow_pickle=False)))
        return isinstance(meta, dict) and "config_hash" in meta
    except (OSError, ValueError, zipfile.BadZipFile, KeyError):
        return False


def cache_entries(folder: Path | None = None) -> list[tuple[str, Path, int]]:
    """``(kind, path, size in bytes)`` of every file of this project in the cache folder (named as its
    entries are and provably written by it: :func:`_ours`)."""
    folder = cache_folder() if folder is None else Path(folder)
    if not folder.is_dir():
        return []
    out = []
    for p in sorted(folder.iterdir()):
        kind = _kind(p.name)
        if kind is not None and _ours(p, kind):
            out.append((kind, p, p.stat().st_size))
    return out


def cache_info(folder: Path | None = None) -> dict:
    """``{"folder", "exists", "total_bytes", "files", "kinds": {kind: {"files", "bytes", "what"}}}``."""
    folder = cache_folder() if folder is None else Path(folder)
    kinds = {k: {"files": 0, "bytes": 0, "what": w} for k, w in KINDS.items()}
    for kind, _p, size in cache_entries(folder):
        kinds[kind]["files"] += 1
        kinds[kind]["bytes"] += size
    return {"folder": str(folder), "exists": folder.is_dir(),
            "files": sum(v["files"] for v in kinds.values()),
            "total_bytes": sum(v["bytes"] for v in kinds.values()), "kinds": kinds}


def clear_cache(kinds: tuple[str, ...] | None = None, folder: Path | None = None,
                dry_run: bool = False) -> tuple[int, int]:
    """Remove the entries of ``kinds`` (default: all); returns (files, bytes) removed (or, with
    ``dry_run``, that would be)."""
    if kinds is not None:
        bad = [k for k in kinds if k not in KINDS]
        if bad:
            raise ValueError(f"--kind must be one of {', '.join(KINDS)}, got {', '.join(bad)}")
    n = size = 0
    for kind, p, s in cache_entries(folder):
        if kinds is None or kind in kinds:
            if not dry_run:
                p.unlink(missing_ok=True)
            n, size = n + 1, size + s
    return n, size


def human_bytes(n: int) -> str:
    """``n`` bytes as B / KB / MB / GB (powers of 1000, one decimal)."""
    for unit, f in (("GB", 1e9), ("MB", 1e6), ("KB", 1e3)):
        if n >= f:
            return f"{n / f:.1f} {unit}"
    return f"{n} B"
