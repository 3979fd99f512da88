"""Embedded episode store (sqlite3): one row per finished episode, written the moment it finishes.

Each row holds the episode's full key (the sweep coordinates, human-readable), the exact parameters
the episode ran with, and a configuration hash over those parameters; the hash is the primary key,
so re-running a sweep skips every hash already present and a changed configuration is a new row.
Every ``put`` is its own committed transaction (WAL journal), so a sweep killed at any moment loses
nothing that had finished. Failures are rows too, with ``status = "failed"`` and the error text.
"""
from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import stat
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping
import fcntl
import subprocess

__all__ = ["STATUS_OK", "STATUS_FAILED", "StoredEpisode", "EpisodeStore", "StoreError", "config_hash",
           "canonical_json", "code_version"]

STATUS_OK = "ok"
STATUS_FAILED = "failed"
_SCHEMA_VERSION = "2"



class StoreError(ValueError):
    """The file given as a store is not a usable episode store (the message names the path)."""


_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (name TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS episodes (
    config_hash TEXT PRIMARY KEY,
    key_json    TEXT NOT NULL,
    params_json TEXT NOT NULL,
    status      TEXT NOT NULL CHECK (status IN ('ok', 'failed')),
    record_json TEXT,
    error       TEXT,
    elapsed_s   REAL NOT NULL,
    finished_at REAL NOT NULL,
    code_version TEXT
);
"""


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace: equal data gives equal text."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)


def code_version(path: str | Path | None = None) -> str | None:
    """``git describe --always --dirty`` of the checkout holding ``path`` (default: this source), or None
    outside a git checkout."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"],
                             cwd=Path(__file__).resolve().parent if path is None else Path(path),
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout.strip() or None) if out.returncode == 0 else None


def config_hash(params: Mapping[str, Any], salt: str = "") -> str:
    """SHA-256 (hex, 16 chars) of the canonical JSON of ``params`` plus an optional ``salt``."""
    text = canonical_json({"params": dict(params), "salt": salt})
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


@dataclass(frozen=True)
class StoredEpisode:
    """One stored episode: its key, parameters, hash, outcome and (if ok) its record."""

    config_hash: str
    key: dict[str, Any]
    params: dict[str, Any]
    status: str
    record: dict[str, Any] | None
    error: str | None
    elapsed_s: float
    code_version: str | None = None

    @property
    def ok(self) -> bool:
        """True when the episode finished and produced a record."""
        return self.status == STATUS_OK


class EpisodeStore:
    """An sqlite3 file of episodes; safe to reopen, resume and read while nothing writes."""

    def __init__(self, path: str | Path, read_only: bool = False) -> None:
        """Open (or create) the store at ``path``; ``read_only=True`` opens an existing store without
        ever writing to it. Anything that is not an episode store (a directory, random bytes, another
        sqlite database) is a :class:`StoreError` naming the path, and the file is left as it was."""
        self.path = Path(path)
        self.read_only = read_only
        self._lock_fh = None
        memory = str(path) == ":memory:"
        if not memory:
            if self.path.is_dir():
                raise StoreError(f"store {self.path}: is a directory, not an episode store (sqlite file)")
            if self.path.exists() and not stat.S_ISREG(self.path.stat().st_mode):  # a FIFO would hang sqlite
                raise StoreError(f"store {self.path}: not a regular file (a FIFO, socket or device), not an "
                                 f"episode store")
            if read_only and not self.path.exists():
                raise StoreError(f"store {self.path}: does not exist")
            if not read_only:
                try:
                    self.path.parent.mkdir(parents=True, exist_ok=True)
                except OSError as e:
                    raise StoreError(f"store {self.path}: cannot create its folder ({e.strerror or e})") from None
        existed = memory or self.path.exists()
        try:
            if read_only:
                self._conn = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True, timeout=30.0)
            else:
                self._conn = sqlite3.connect(str(path), timeout=30.0)
            tables = {r[0] for r in self._conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if existed and not memory and tables and not {"meta", "episodes"} <= tables:
                raise StoreError(f"store {self.path}: an sqlite database with tables {sorted(tables)}, not an "
                                 f"episode store; refusing to modify it")
            if existed and "episodes" in tables:
                self._check_columns()
            if read_only:
                row = self._conn.execute("SELECT value FROM meta WHERE name='schema'").fetchone()
                if row is None or row[0] not in ("1", _SCHEMA_VERSION):
                    raise StoreError(f"store {self.path}: schema version {row and row[0]!r}, this code reads "
                                     f"{_SCHEMA_VERSION!r}")
                self._has_code_version = row[0] == _SCHEMA_VERSION
                return
            self._has_code_version = True
            if not memory:
                self._conn.execute("PRAGMA journal_mode=WAL")
            self._conn.execute("PRAGMA synchronous=NORMAL")
            with self._conn:
                self._conn.executescript(_SCHEMA)
                row = self._conn.execute("SELECT value FROM meta WHERE name='schema'").fetchone()
                if row is None:
                    self._conn.execute("INSERT INTO meta VALUES ('schema', ?)", (_SCHEMA_VERSION,))
                elif row[0] == "1":  # v1 had no code_version column
                    self._conn.execute("ALTER TABLE episodes ADD COLUMN code_version TEXT")
                    self._conn.execute("UPDATE meta SET value = ? WHERE name = 'schema'", (_SCHEMA_VERSION,))
                elif row[0] != _SCHEMA_VERSION:
                    raise StoreError(
                        f"store {self.path}: schema version {row[0]!r}, this code reads {_SCHEMA_VERSION!r}"
                    )
            if not memory:  # a read-only file or folder is found now, not after the first episode
                try:
                    with self._conn:
                        self._conn.execute("INSERT OR REPLACE INTO meta VALUES ('write_probe', '1')")
                        self._conn.execute("DELETE FROM meta WHERE name = 'write_probe'")
                except sqlite3.Error as e:
                    raise StoreError(f"store {self.path}: cannot be written ({e}); make it writable, or read it "
                                     f"with --from-store, or use another --store") from None
        except (sqlite3.Error, StoreError) as e:
            conn = getattr(self, "_conn", None)
            if conn is not None:
                conn.close()
            if isinstance(e, StoreError):
                raise
            if "readonly" in str(e):
                raise StoreError(f"store {self.path}: cannot be written ({e}); make it writable, or read it "
                                 f"with --from-store, or use another --store") from None
            raise StoreError(f"store {self.path}: not a readable episode store ({e})") from None

    def _check_columns(self) -> None:
        have = {r[1] for r in self._conn.execute("PRAGMA table_info(episodes)")}
        need = {"config_hash", "key_json", "params_json", "status", "record_json", "error", "elapsed_s",
                "finished_at"}
        if not need <= have:
            raise StoreError(f"store {self.path}: its episodes table lacks the columns "
                             f"{', '.join(sorted(need - have))}; not an episode store this code can read")

    def _writable(self) -> None:
        if self.read_only:
            raise StoreError(f"store {self.path}: opened read-only")

    @property
    def _columns(self) -> str:
        return _COLUMNS if self._has_code_version else _COLUMNS.replace("code_version", "NULL")

    def lock(self) -> None:
        """Take this store for one writer (a sweep) until :meth:`close`; a second sweep on the same store
        gets a :class:`StoreError` saying it is in use (an advisory ``flock`` on ``<store>.lock``, released
        by the operating system if the process dies)."""
        self._writable()
        if str(self.path) == ":memory:" or self._lock_fh is not None:
            return

        lock_path = self.path.with_name(self.path.name + ".lock")
        try:  # never through a symlink (it would overwrite what it points to), never a FIFO (it would hang)
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
        except OSError as e:
            why = "it is a symlink" if lock_path.is_symlink() else (e.strerror or str(e))
            raise StoreError(f"store {self.path}: cannot use its lock file {lock_path} ({why})") from None
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise StoreError(f"store {self.path}: its lock file {lock_path} is not a regular file (a FIFO, socket "
                             f"or device); remove it")
        fh = os.fdopen(fd, "a+")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.seek(0)
            holder = fh.read().strip()
            fh.close()
            raise StoreError(f"store {self.path}: in use by another sweep ({holder or 'unknown process'}); wait for "
                             f"it to finish or use another --store") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()} since {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
        fh.flush()
        self._lock_fh = fh

    # -- writing ---------------------------------------------------------------------------
    def put(
        self,
        config_hash: str,
        key: Mapping[str, Any],
        params: Mapping[str, Any],
        status: str,
        record: Mapping[str, Any] | None = None,
        error: str | None = None,
        elapsed_s: float = 0.0,
        code_version: str | None = None,
    ) -> None:
        """Store (or replace) one finished episode and commit at once (``code_version``: provenance)."""
        self._writable()
        if status not in (STATUS_OK, STATUS_FAILED):
            raise ValueError(f"status must be 'ok' or 'failed', got {status!r}")
        if status == STATUS_OK and record is None:
            raise ValueError("record is required when status is 'ok'")
        try:
            self._insert(config_hash, key, params, status, record, error, elapsed_s, code_version)
        except sqlite3.Error as e:  # e.g. the disk filled up: a one-line error, the episodes before it stay
            raise StoreError(f"store {self.path}: cannot store an episode ({e})") from None

    def _insert(self, config_hash, key, params, status, record, error, elapsed_s, code_version) -> None:
        with self._conn:
            self._conn.execute(
                "INSERT OR REPLACE INTO episodes (config_hash, key_json, params_json, status, record_json, error, "
                "elapsed_s, finished_at, code_version) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    config_hash,
                    canonical_json(dict(key)),
                    canonical_json(dict(params)),
                    status,
                    None if record is None else canonical_json(dict(record)),
                    error,
                    float(elapsed_s),
                    time.time(),
                    code_version,
                ),
            )

    def delete(self, hashes: Iterable[str]) -> int:
        """Remove the given episodes (e.g. failures to retry); returns how many were removed."""
        self._writable()
        hashes = list(hashes)
        with self._conn:
            cur = self._conn.executemany("DELETE FROM episodes WHERE config_hash = ?", [(h,) for h in hashes])
        return cur.rowcount if cur.rowcount >= 0 else 0

    # -- reading ---------------------------------------------------------------------------
    def hashes(self, status: str | None = None) -> set[str]:
        """Configuration hashes present (optionally only those with ``status``)."""
        if status is None:
            rows = self._conn.execute("SELECT config_hash FROM episodes")
        else:
            rows = self._conn.execute("SELECT config_hash FROM episodes WHERE status = ?", (status,))
        return {r[0] for r in rows}

    def get(self, config_hash: str) -> StoredEpisode | None:
        """The episode stored under ``config_hash``, or ``None``."""
        row = self._conn.execute(
            f"SELECT {self._columns} FROM episodes WHERE config_hash = ?", (config_hash,)
        ).fetchone()
        return None if row is None else _to_episode(row, self.path)

    def episodes(self, hashes: Iterable[str] | None = None) -> list[StoredEpisode]:
        """Stored episodes (all, or those among ``hashes``), sorted by hash for a stable order."""
        if hashes is None:
            rows = self._conn.execute(f"SELECT {self._columns} FROM episodes ORDER BY config_hash").fetchall()
            return [_to_episode(r, self.path) for r in rows]
        found = [self.get(h) for h in sorted(set(hashes))]
        return [e for e in found if e is not None]

    def __len__(self) -> int:
        return int(self._conn.execute("SELECT COUNT(*) FROM episodes").fetchone()[0])

    def __iter__(self) -> Iterator[StoredEpisode]:
        return iter(self.episodes())

    def close(self) -> None:
        """Close the database connection (and release the writer's lock)."""
        self._conn.close()
        if self._lock_fh is not None:
            self._lock_fh.close()
            self._lock_fh = None

    def __enter__(self) -> "EpisodeStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_COLUMNS = "config_hash, key_json, params_json, status, record_json, error, elapsed_s, code_version"


def _to_episode(row: tuple, path: Any = "") -> StoredEpisode:
    h, key_json, params_json, status, record_json, error, elapsed_s, code_version = row
    try:
        key, params = json.loads(key_json), json.loads(params_json)
        record = None if record_json is None else json.loads(record_json)
        if not isinstance(key, dict) or not isinstance(params, dict) or not (record is None or isinstance(record, dict)):
            raise ValueError("key, parameters and record must be JSON objects")
        elapsed = float(elapsed_s)
    except (TypeError, ValueError) as e:
        raise StoreError(f"store {path}: episode {h!r} is damaged ({e})") from None
    return StoredEpisode(
        config_hash=h,
        key=key,
        params=params,
        status=status,
        record=record,
        error=error,
        elapsed_s=elapsed,
        code_version=code_version,
    )
