"""Tests of the embedded episode store (sqlite3)."""
import math
import sqlite3
from pathlib import Path

import pytest

from contingency.sweep.store import STATUS_FAILED, STATUS_OK, EpisodeStore, canonical_json, code_version, config_hash


def test_config_hash_is_order_independent_and_sensitive():
    a = {"planner": "max-ttl", "seed": 1, "prior": 0.8}
    b = {"prior": 0.8, "seed": 1, "planner": "max-ttl"}
    assert config_hash(a) == config_hash(b)
    assert config_hash(a) != config_hash({**a, "prior": 0.2})
    assert config_hash(a) != config_hash(a, salt="other-episode-fn")
    assert canonical_json(a) == canonical_json(b)


def test_put_get_roundtrip_and_persistence(tmp_path):
    path = tmp_path / "sub" / "eps.sqlite"
    rec = {"collision": False, "min_distance_m": 1.25, "goal_distance_m": 3.0, "branch_time_s": math.inf,
           "confidence_reached_s": None}
    with EpisodeStore(path) as st:
        st.put("h1", {"planner": "p", "seed": 0}, {"planner": "p", "seed": 0}, STATUS_OK, rec, elapsed_s=0.5)
        st.put("h2", {"planner": "q", "seed": 0}, {"planner": "q", "seed": 0}, STATUS_FAILED,
               error="RuntimeError: solver failed")
        assert len(st) == 2
    with EpisodeStore(path) as st:  # reopened: everything committed
        assert st.hashes() == {"h1", "h2"}
        assert st.hashes(STATUS_OK) == {"h1"}
        assert st.hashes(STATUS_FAILED) == {"h2"}
        e1 = st.get("h1")
        assert e1.ok and e1.record == rec and e1.key == {"planner": "p", "seed": 0} and e1.elapsed_s == 0.5
        assert math.isinf(e1.record["branch_time_s"])
        e2 = st.get("h2")
        assert not e2.ok and e2.record is None and "solver failed" in e2.error
        assert st.get("nope") is None
        assert [e.config_hash for e in st.episodes()] == ["h1", "h2"]
        assert [e.config_hash for e in st.episodes(["h2", "zz"])] == ["h2"]


def test_put_replaces_and_delete(tmp_path):
    with EpisodeStore(tmp_path / "s.sqlite") as st:
        st.put("h", {}, {}, STATUS_FAILED, error="boom")
        st.put("h", {}, {}, STATUS_OK, {"x": 1})
        assert len(st) == 1 and st.get("h").ok
        assert st.delete(["h"]) == 1
        assert len(st) == 0


def test_bad_input_is_rejected(tmp_path):
    with EpisodeStore(tmp_path / "s.sqlite") as st:
        with pytest.raises(ValueError, match="status"):
            st.put("h", {}, {}, "done", {"x": 1})
        with pytest.raises(ValueError, match="record is required"):
            st.put("h", {}, {}, STATUS_OK, None)


def test_schema_mismatch_is_a_clear_error(tmp_path):
    path = tmp_path / "s.sqlite"
    EpisodeStore(path).close()
    con = sqlite3.connect(path)
    with con:
        con.execute("UPDATE meta SET value='999' WHERE name='schema'")
    con.close()
    with pytest.raises(ValueError, match="schema version"):
        EpisodeStore(path)


def test_code_version_is_stored_and_v1_stores_are_migrated(tmp_path):
    with EpisodeStore(tmp_path / "s.sqlite") as st:
        st.put("h", {}, {}, STATUS_OK, {"x": 1}, code_version="abc123-dirty")
        st.put("g", {}, {}, STATUS_OK, {"x": 2})
        assert st.get("h").code_version == "abc123-dirty" and st.get("g").code_version is None
    old = tmp_path / "v1.sqlite"  # a store written by schema 1 (no code_version column)
    con = sqlite3.connect(old)
    with con:
        con.executescript("""
            CREATE TABLE meta (name TEXT PRIMARY KEY, value TEXT NOT NULL);
            INSERT INTO meta VALUES ('schema', '1');
            CREATE TABLE episodes (config_hash TEXT PRIMARY KEY, key_json TEXT NOT NULL, params_json TEXT NOT NULL,
                status TEXT NOT NULL, record_json TEXT, error TEXT, elapsed_s REAL NOT NULL, finished_at REAL NOT NULL);
            INSERT INTO episodes VALUES ('h1', '{}', '{}', 'ok', '{"x": 1}', NULL, 0.5, 0.0);
        """)
    con.close()
    before = old.read_bytes()
    with EpisodeStore(old, read_only=True) as st:  # read-only: readable as v1, not migrated
        assert st.get("h1").record == {"x": 1} and st.get("h1").code_version is None
        assert [e.config_hash for e in st.episodes()] == ["h1"]
        with pytest.raises(ValueError, match="opened read-only"):
            st.put("h3", {}, {}, STATUS_OK, {"x": 3})
        with pytest.raises(ValueError, match="opened read-only"):
            st.delete(["h1"])
    assert old.read_bytes() == before
    with EpisodeStore(old) as st:
        e = st.get("h1")
        assert e.record == {"x": 1} and e.code_version is None
        st.put("h2", {}, {}, STATUS_OK, {"x": 2}, code_version="v")
        assert st.get("h2").code_version == "v"


def test_code_version_of_this_checkout():
    """In a git checkout it is ``git describe --always --dirty`` of the source (asked independently
    here); outside one (an installed package) it is None."""
    import subprocess

    import contingency.sweep.store as store_mod

    src = Path(store_mod.__file__).resolve().parent
    res = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=src, capture_output=True, text=True)
    v = code_version()
    if res.returncode == 0:
        assert isinstance(v, str) and v == res.stdout.strip() and len(v) >= 7
    else:
        assert v is None
