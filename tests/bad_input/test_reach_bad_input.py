"""Bad input to reach: likelihoods that are not distributions, damaged or swapped stored solutions and
Q tables, out-of-range CLI settings and unwritable outputs (one-line errors, exit 2, nothing answered
from a wrong file)."""
from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

import reach
from reach.cli import main as reach_main
from reach.scenarios import cache, intersection
from reach.solve import Solution, SolutionFileError, solve

from tests.helpers.systems import chain_system


def test_tests_never_use_the_users_cache():
    home_cache = Path.home() / ".cache" / "reach"
    assert Path(cache.cache_dir()).resolve() != home_cache.resolve()


def test_a_likelihood_whose_rows_do_not_sum_to_one_is_an_error():
    system, _grid = chain_system()
    x = np.zeros((4, 1))
    p = system.probabilities(x)
    assert np.allclose(p.sum(axis=1), 1.0)  # the honest one passes

    def half(x):
        return 0.5 * system.likelihood(x)

    bad = reach.JointSystem(system.dynamics, system.learner, 3, 1, likelihood=half, name="half")
    with pytest.raises(ValueError, match=r"likelihood of system 'half'.*must sum to 1.*sums to 0.5"):
        bad.probabilities(x)
    q = reach.Query(reach.BeliefTarget(0, 0.9), reach.LikelyControls(0, 0.27))
    with pytest.raises(ValueError, match="must sum to 1"):
        solve(bad, _grid, q, 3)


def _small_solution():
    system, grid = chain_system()
    q = reach.Query(reach.BeliefTarget(0, 0.9), reach.AllControls(), "max")
    return solve(system, grid, q, 6, config={"goal": 0, "threshold": 0.27}), system, q


def _damage(kind: str, good: Path, path: Path, sol: Solution) -> None:
    data = good.read_bytes()
    if kind == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "directory":
        path.mkdir()
    elif kind == "no meta":
        with open(path, "wb") as fh:
            np.savez(fh, values=sol.values)
    elif kind == "non-finite values":
        v = sol.values.copy()
        v[2, 3] = np.nan
        Solution(sol.grid, v, sol.dt, sol.mode, sol.strategy, sol.tol, sol.stats, sol.config).save(path)
    elif kind == "wrong shape":
        Solution(sol.grid, sol.values[:, :-1], sol.dt, sol.mode, sol.strategy, sol.tol, sol.stats,
                 sol.config).save(path)
    elif kind == "edited meta":
        with np.load(good) as d:
            meta = json.loads(str(d["meta"]))
            values = d["values"]
        meta["config"]["user"]["threshold"] = 0.5  # edited after saving: the hash no longer matches
        with open(path, "wb") as fh:
            np.savez(fh, values=values, meta=np.array(json.dumps(meta)))
    else:
        raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["truncated", "empty", "directory", "no meta", "non-finite values", "wrong shape",
                                  "edited meta"])
def test_a_damaged_solution_file_never_answers(tmp_path, kind):
    sol, system, q = _small_solution()
    good = tmp_path / "good.npz"
    sol.save(good)
    back = Solution.load(good, system, q, expect={"user": {"goal": 0, "threshold": 0.27}, "strategy": "max"})
    assert np.array_equal(back.values, sol.values)
    path = tmp_path / "bad.npz"
    _damage(kind, good, path, sol)
    with pytest.raises(SolutionFileError, match=str(path)):
        Solution.load(path, system, q)


@pytest.mark.parametrize("expect", [{"strategy": "min"}, {"user": {"goal": 1, "threshold": 0.27}},
                                    {"user": {"goal": 0, "threshold": 0.3}}, {"steps": 7}])
def test_a_swapped_solution_file_is_refused(tmp_path, expect):
    sol, system, q = _small_solution()
    sol.save(tmp_path / "s.npz")
    with pytest.raises(SolutionFileError, match="does not match the requested one"):
        Solution.load(tmp_path / "s.npz", system, q, expect=expect)


@pytest.fixture
def tmp_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("REACH_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_the_intersection_cache_recomputes_damaged_or_swapped_entries(tmp_cache):
    model = intersection.build_model("reference")
    start = model.joint_state(model.config.start, 0.5)[None]
    fresh = model.solve(0)
    ttl = float(fresh.ttl(start)[0])
    # docs/intersection.md ("Reproduction"): 0.4454 s at b = 0.5, and 0.5345 s exactly from b = 9/19
    assert ttl == pytest.approx(0.4454, abs=5e-5)
    assert float(fresh.ttl(model.joint_state(model.config.start, 9 / 19)[None])[0]) == pytest.approx(0.5345, abs=5e-5)
    v_files = sorted(tmp_cache.glob("intersection-V-*.npz"))
    assert len(v_files) == 1
    other = model.solve(1)  # another goal's solution, swapped into this goal's cache entry
    v1 = [f for f in tmp_cache.glob("intersection-V-*.npz") if f != v_files[0]][0]
    shutil.copy(v1, v_files[0])
    with pytest.warns(UserWarning, match="does not match the requested one"):
        again = model.solve(0)
    assert float(again.ttl(start)[0]) == ttl and float(other.ttl(start)[0]) != ttl
    v_files[0].write_bytes(v_files[0].read_bytes()[:100])  # truncated
    with pytest.warns(UserWarning, match="damaged"):
        assert float(model.solve(0).ttl(start)[0]) == ttl
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the rewritten entry is good again: no warning
        assert float(model.solve(0).ttl(start)[0]) == ttl
    v_files[0].unlink()
    v_files[0].mkdir()
    with pytest.raises(ValueError, match="is a directory"):
        model.solve(0)
    q_file = next(tmp_cache.glob("intersection-Q-*.npz"))
    q_file.write_bytes(b"not a numpy file")
    with pytest.warns(UserWarning, match="Q-table cache entry .* is damaged"):
        m2 = intersection.build_model("reference")
    assert np.array_equal(m2.human.q, model.human.q)
    with np.load(q_file) as d:
        meta = str(d["meta"])
    with open(q_file, "wb") as fh:  # a readable array of the wrong shape (its checksum is recomputed)
        q = np.full((2, 7, 3), 0.5)
        np.savez(fh, q=q, meta=np.array(meta.replace(json.loads(meta)["sha256"], intersection.q_table_checksum(q))))
    with pytest.warns(UserWarning, match="expected"):
        m3 = intersection.build_model("reference")
    assert np.array_equal(m3.human.q, model.human.q)


@pytest.mark.parametrize("argv, needle", [
    (["ttl", "intersection", "--human-speed", "1e9"], "--human-speed must be in (0, 20] m/s"),
    (["ttl", "intersection", "--human-speed", "0"], "--human-speed must be in (0, 20] m/s"),
    (["ttl", "intersection", "--prior", "1.5"], "--prior must lie in the open interval (0, 1)"),
    (["plot", "intersection", "--heading", "nan"], "--heading must be a finite angle"),
    (["plot", "intersection", "--out", "/proc/no-such-folder/x"], "--out /proc/no-such-folder/x: cannot create"),
])
def test_reach_cli_bad_settings_are_one_line_errors(capsys, argv, needle):
    assert reach_main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and needle in err, err


def test_reach_cli_existing_file_as_out(tmp_path, capsys):
    f = tmp_path / "f"
    f.write_text("keep")
    assert reach_main(["plot", "intersection", "--out", str(f)]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err and f.read_text() == "keep"


@pytest.mark.parametrize("steps", ["20", 2.5, True, 0])
def test_steps_is_named(steps):
    with pytest.raises(ValueError, match=r"steps \(horizon\) must be a positive integer"):
        intersection.preset_config("reference", steps=steps)


def test_outside_grid_says_which_queries_were_clamped():
    sol, _system, _q = _small_solution()
    lo, hi = sol.grid.axes[1].lo, sol.grid.axes[1].hi
    z = np.array([[4.0, 0.0], [-1.0, 0.0], [8.0, 0.0], [8.5, 0.0], [4.0, hi + 1.0], [4.0, lo]])
    assert sol.outside_grid(z).tolist() == [False, True, False, True, True, False]
    # the answer outside is the clamped state's
    assert np.array_equal(sol.ttl(z[[1]]), sol.ttl(np.array([[0.0, 0.0]])))


def test_sigterm_during_a_cache_write_leaves_no_partial_file(tmp_path, monkeypatch, capsys):
    """reach unwinds SIGTERM as SIGINT (it used to die on the default handler, leaving the entry's .tmp
    file): exit 130, one line, nothing partial in the cache folder."""
    import os
    import signal

    from reach import cli as reach_cli
    from reach.scenarios import cache

    class Dies:
        def save(self, path):
            with open(path, "wb") as fh:
                fh.write(b"half an entry")
            os.kill(os.getpid(), signal.SIGTERM)

    def info(*a, **k):
        cache.publish(Dies(), tmp_path / "intersection-V-0123.npz")
        raise AssertionError("SIGTERM did not unwind")

    monkeypatch.setattr(cache, "cache_info", info)
    before = signal.getsignal(signal.SIGTERM)
    assert reach_cli.main(["cache", "info"]) == 130
    assert capsys.readouterr().err.strip() == "reach: interrupted; nothing partial was cached, run again to resume"
    assert list(tmp_path.iterdir()) == [] and signal.getsignal(signal.SIGTERM) == before
