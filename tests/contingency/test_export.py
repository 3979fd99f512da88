"""``contingency export``: one row per stored episode with its key, config and record fields, for pandas."""
from __future__ import annotations

import csv

from contingency import cli
from contingency.sweep.store import EpisodeStore


def test_export_writes_one_row_per_episode_with_key_config_and_record_columns(tmp_path, capsys):
    cfg = tmp_path / "s.toml"
    cfg.write_text('planners = ["safeguard-all", "max-ttl"]\ndrivers = ["noisily-rational"]\nseeds = 1\n'
                   '[levels.robot_speed]\nslow = 2.0\nfast = 5.0\n')
    store = tmp_path / "out" / "episodes.sqlite"
    assert cli.main(["table", "--config", str(cfg), "--episode-fn", "tests.helpers.episodes:fake_episode",
                     "--no-progress", "--workers", "0", "--out", str(tmp_path / "out")]) == 0
    capsys.readouterr()
    assert cli.main(["export", str(store)]) == 0
    rows = list(csv.DictReader(open(tmp_path / "out" / "episodes.csv")))
    with EpisodeStore(store, read_only=True) as st:
        assert len(rows) == len(st) > 0
    r = rows[0]
    for col in ("config_hash", "status", "key.planner", "key.prior", "key.robot_speed", "config.robot_speed",
                "config.planner", "record.collision", "record.goal_distance_m"):
        assert col in r, col
    assert {row["key.robot_speed"] for row in rows} == {"slow", "fast"}
    assert {float(row["config.robot_speed"]) for row in rows} == {2.0, 5.0}
    assert not any(c.startswith("record.times_s") for c in r)  # per-step traces left out
    assert "episodes written" in capsys.readouterr().err


def test_export_refuses_a_missing_store_and_a_folder_as_output(tmp_path, capsys):
    assert cli.main(["export", str(tmp_path / "none.sqlite")]) == 2
    assert "no such episode store" in capsys.readouterr().err
    assert cli.main(["export", str(tmp_path / "none.sqlite"), "--out", str(tmp_path)]) == 2
    assert "--out" in capsys.readouterr().err
