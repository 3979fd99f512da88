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
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

__all__ = ["STATUS_OK", "STATUS_FAILED", "StoredEpisode", "EpisodeStore", "config_hash", "canonical_json",
           "code_version"]

STATUS_OK = "ok"
STATUS_FAILED = "failed"
_SCHEMA_VERSION = "2"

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


def code_version() -> str | None:
    """``git describe --always --dirty`` of this source checkout, or None outside a git checkout."""
    import subprocess

    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=Path(__file__).resolve().parent,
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

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if str(path) != ":memory:":
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self._conn = sqlite3.connect(str(path), timeout=30.0)
        if str(path) != ":memory:":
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
                raise ValueError(
                    f"store {self.path}: schema version {row[0]!r}, this code reads {_SCHEMA_VERSION!r}"
                )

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
        if status not in (STATUS_OK, STATUS_FAILED):
            raise ValueError(f"status must be 'ok' or 'failed', got {status!r}")
        if status == STATUS_OK and record is None:
            raise ValueError("record is required when status is 'ok'")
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
            f"SELECT {_COLUMNS} FROM episodes WHERE config_hash = ?", (config_hash,)
        ).fetchone()
        return None if row is None else _to_episode(row)

    def episodes(self, hashes: Iterable[str] | None = None) -> list[StoredEpisode]:
        """Stored episodes (all, or those among ``hashes``), sorted by hash for a stable order."""
        if hashes is None:
            rows = self._conn.execute(f"SELECT {_COLUMNS} FROM episodes ORDER BY config_hash").fetchall()
            return [_to_episode(r) for r in rows]
        found = [self.get(h) for h in sorted(set(hashes))]
        return [e for e in found if e is not None]

    def __len__(self) -> int:
        return int(self._conn.execute("SELECT COUNT(*) FROM episodes").fetchone()[0])

    def __iter__(self) -> Iterator[StoredEpisode]:
        return iter(self.episodes())

    def close(self) -> None:
        """Close the database connection."""
        self._conn.close()

    def __enter__(self) -> "EpisodeStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_COLUMNS = "config_hash, key_json, params_json, status, record_json, error, elapsed_s, code_version"


def _to_episode(row: tuple) -> StoredEpisode:
    h, key_json, params_json, status, record_json, error, elapsed_s, code_version = row
    return StoredEpisode(
        config_hash=h,
        key=json.loads(key_json),
        params=json.loads(params_json),
        status=status,
        record=None if record_json is None else json.loads(record_json),
        error=error,
        elapsed_s=float(elapsed_s),
        code_version=code_version,
    )
