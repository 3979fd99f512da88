"""``contingency export STORE``: one row per stored episode, for pandas (CSV, or Parquet where pyarrow is
installed).

Columns, in order: ``config_hash``, ``status`` ("ok" | "failed"), ``error`` (the failure's message),
``elapsed_s``, ``code_version``; ``key.<field>`` for the sweep's key (planner, prior kind, goal, driver,
seed and the level NAMES, e.g. ``key.human_start`` = "far_left"); ``config.<field>`` for every
EpisodeConfig field the episode ran with (the level VALUES; lists as JSON); ``record.<field>`` for every
scalar of the episode record (``collision``, ``min_distance_m``, ``goal_distance_m``,
``certified_min_distance_m``, ...: per-step traces are left out; lists and mappings as JSON). An empty
cell is a missing value. Load with ``pandas.read_csv(path)``.
"""
from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable

from contingency.sweep.store import EpisodeStore, StoredEpisode

__all__ = ["episode_rows", "export_store", "TRACE_FIELDS"]

TRACE_FIELDS = ("times_s", "belief", "human_actions", "observed_actions", "robot_states", "human_states",
                "applied_controls", "branch_times_s", "observed_action_likelihoods", "frames")
"""Per-step record lists left out of the export (one row per episode)."""


def _cell(v: Any) -> Any:
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v, sort_keys=True)
    return v


def episode_rows(episodes: Iterable[StoredEpisode]) -> tuple[list[str], list[dict[str, Any]]]:
    """(columns, rows) of the export (module docstring)."""
    rows, keys, params, recs = [], [], [], []
    for e in episodes:
        row = {"config_hash": e.config_hash, "status": e.status, "error": e.error, "elapsed_s": e.elapsed_s,
               "code_version": e.code_version}
        for k, v in e.key.items():
            row[f"key.{k}"] = _cell(v)
            keys.append(f"key.{k}")
        for k, v in e.params.items():
            row[f"config.{k}"] = _cell(v)
            params.append(f"config.{k}")
        for k, v in (e.record or {}).items():
            if k not in TRACE_FIELDS:
                row[f"record.{k}"] = _cell(v)
                recs.append(f"record.{k}")
        rows.append(row)
    head = ["config_hash", "status", "error", "elapsed_s", "code_version"]
    cols = head + list(dict.fromkeys(keys)) + sorted(set(params)) + list(dict.fromkeys(recs))
    return cols, rows


def export_store(store: str | Path, out: str | Path, fmt: str = "csv") -> int:
    """Write every episode of ``store`` to ``out`` (``fmt`` "csv" or "parquet"), atomically (a temporary file
    beside it, then renamed); returns the number of rows. ValueError naming the problem."""
    if fmt not in ("csv", "parquet"):
        raise ValueError(f"--format must be csv or parquet, got {fmt!r}")
    if not Path(store).is_file():
        raise ValueError(f"STORE {store}: no such episode store (a file written by contingency table)")
    with EpisodeStore(store, read_only=True) as st:
        cols, rows = episode_rows(st.episodes())
    out = Path(out)
    if fmt == "parquet":
        try:
            import pandas as pd  # optional: Parquet needs pandas and pyarrow, not dependencies of this project
        except ImportError:
            raise ValueError("--format parquet needs pandas and pyarrow (pip install pandas pyarrow); "
                             "--format csv needs nothing") from None
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=str(out.parent.resolve()))
    try:
        if fmt == "csv":
            buf = io.StringIO()
            w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
            w.writeheader()
            for r in rows:
                w.writerow({c: ("" if r.get(c) is None else r.get(c)) for c in cols})
            with os.fdopen(fd, "w") as fh:
                fh.write(buf.getvalue())
        else:
            os.close(fd)
            try:
                pd.DataFrame(rows, columns=cols).to_parquet(tmp, index=False)
            except ImportError:
                raise ValueError("--format parquet needs pyarrow (pip install pyarrow); --format csv needs "
                                 "nothing") from None
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return len(rows)
