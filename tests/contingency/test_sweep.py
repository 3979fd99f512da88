"""Tests of the sweep machinery: spec validation, expansion, backends, resume after a kill, failures.

The episode function is a small real one of our own (:func:`tests.helpers.episodes.fake_episode`): a
deterministic pure function of the episode parameters (seeded by them) that raises for planner "boom"
and kills its own worker process for planner "crash". Workers import it by module name (the repository
root is on sys.path under pytest, and spawn workers inherit sys.path).
"""
from __future__ import annotations

import dataclasses
import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from contingency.sweep.store import STATUS_FAILED, EpisodeStore
from tests.helpers.episodes import fake_episode, imports_probe
from contingency.sweep import (
    NA_PRIOR,
    SweepSpec,
    apply_overrides,
    expand,
    load_spec,
    main,
    run_sweep,
)

ROOT = Path(__file__).resolve().parents[2]  # on a subprocess's path, tests.helpers imports
PLANNERS = ("safeguard-all", "heuristic", "max-ttl", "adaptive-ttl", "boom", "crash")
DRIVERS = ("noisily-rational", "rational")


def _raw(**kw) -> dict:
    raw = {
        "name": "t",
        "planners": ["safeguard-all", "heuristic", "max-ttl"],
        "drivers": ["noisily-rational"],
        "goals": ["straight", "left"],
        "priors": {"correct": 0.8, "incorrect": 0.2, "uniform": 0.5},
        "levels": {"robot_speed": {"stopped": 0.0, "fast": 5.0}, "human_speed": {"slow": 4.0}},
        "seeds": 2,
    }
    raw.update(kw)
    return raw


def _spec(**kw) -> SweepSpec:
    return SweepSpec.from_dict(_raw(**kw))


def _snapshot(store: EpisodeStore) -> list[tuple]:
    """Everything stored except wall-clock timing."""
    return [(e.config_hash, e.key, e.params, e.status, e.record, (e.error or "").splitlines()[:1])
            for e in store.episodes()]


def _run(spec, path, **kw):
    kw.setdefault("episode_fn", fake_episode)
    kw.setdefault("progress", False)
    kw.setdefault("known_planners", PLANNERS)
    kw.setdefault("known_drivers", DRIVERS)
    with EpisodeStore(path) as st:
        report = run_sweep(spec, st, **kw)
        return report, _snapshot(st)


# ------------------------------------------------------------------------------ spec + expansion
def test_expand_counts_priors_and_order():
    spec = _spec()
    eps = expand(spec)
    # per seed, per speed combo, per goal: safeguard once + 2 planners x 3 priors
    assert len(eps) == 2 * 2 * 2 * (1 + 2 * 3)
    assert len({e.config_hash for e in eps}) == len(eps)
    assert [e.key["seed"] for e in eps[: len(eps) // 2]] == [0] * (len(eps) // 2)  # seed outermost
    sg = [e for e in eps if e.key["planner"] == "safeguard-all"]
    assert {e.key["prior"] for e in sg} == {NA_PRIOR} and {e.params["prior"] for e in sg} == {0.5}
    by = {(e.key["planner"], e.key["prior"], e.key["goal"]): e.params["prior"] for e in eps}
    assert by[("max-ttl", "correct", "straight")] == 0.8
    assert by[("max-ttl", "correct", "left")] == pytest.approx(0.2)  # b(straight) = 1 - 0.8
    assert by[("max-ttl", "incorrect", "left")] == pytest.approx(0.8)
    assert by[("heuristic", "uniform", "left")] == 0.5
    e = eps[0]
    assert e.params["robot_speed"] in (0.0, 5.0) and e.key["robot_speed"] in ("stopped", "fast")
    assert expand(spec) == eps  # deterministic


def test_list_valued_levels():
    spec = _spec(levels={"human_start": {"near": [-2.0, -16.0, 1.5708], "far": [-2, -25, 1.5708]}})
    starts = {tuple(e.params["human_start"]) for e in expand(spec)}
    assert starts == {(-2.0, -16.0, 1.5708), (-2.0, -25.0, 1.5708)}
    with pytest.raises(ValueError, match=r"levels.human_start.near\[1\] must be a finite number"):
        _spec(levels={"human_start": {"near": [-2.0, "x"]}})
    with pytest.raises(ValueError, match="non-empty list"):
        _spec(levels={"human_start": {"near": []}})


def test_seed_list_seed_base_and_episode_fields():
    spec = _spec(seeds=[3, 7], episode={"delay_s": 0.0})
    assert spec.seeds == (3, 7)
    assert _spec(seeds=2, seed_base=10).seeds == (10, 11)
    assert all(e.params["delay_s"] == 0.0 for e in expand(spec))


@pytest.mark.parametrize(
    "change, match",
    [
        ({"bogus": 1}, "unknown key"),
        ({"planners": []}, "planners must not be empty"),
        ({"planners": ["a", "a"]}, "duplicates"),
        ({"drivers": 3}, "drivers must be a list"),
        ({"goals": ["right"]}, "goals"),
        ({"priors": {"correct": 1.5}}, r"priors.correct \(probability on the true goal\) must lie in the open interval \(0, 1\), got 1.5"),
        ({"priors": {"correct": 0.0}}, "priors.correct"),
        ({"priors": {"n/a": 0.5}}, "reserved"),
        ({"levels": {"robot_speed": {"fast": "quick"}}}, "levels.robot_speed.fast must be a finite number"),
        ({"levels": {"robot_speed": {}}}, "levels.robot_speed must be a non-empty table"),
        ({"levels": {"seed": {"a": 1.0}}}, "sweep axis"),
        ({"seeds": 0}, "seeds = 0"),
        ({"seeds": [1, 1]}, "duplicates"),
        ({"seeds": 2.5}, "seeds must be"),
        ({"seed_base": -1}, "seed_base"),
        ({"episode": {"robot_speed": 1.0}}, "sweep axes"),
        ({"name": 3}, "name must be a string"),
    ],
)
def test_malformed_spec_is_a_clear_error(change, match):
    with pytest.raises(ValueError, match=match):
        SweepSpec.from_dict(_raw(**change), source="cfg.toml")


def test_load_spec_file_errors_and_overrides(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_spec(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("planners = [\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_spec(bad)
    good = tmp_path / "good.toml"
    good.write_text(textwrap.dedent("""
        name = "g"
        planners = ["max-ttl"]
        drivers = ["rational"]
        seeds = 1
        [levels.robot_speed]
        slow = 2.0
    """))
    spec = load_spec(good, ["seeds=3", "priors.correct=0.9", "levels.robot_speed.fast=5",
                            'planners=["heuristic", "max-ttl"]', "name=renamed"])
    assert spec.seeds == (0, 1, 2) and spec.priors["correct"] == 0.9
    assert spec.levels["robot_speed"] == {"slow": 2.0, "fast": 5.0}
    assert spec.planners == ("heuristic", "max-ttl") and spec.name == "renamed"
    with pytest.raises(ValueError, match="KEY=VALUE"):
        apply_overrides({}, ["seeds"])
    with pytest.raises(ValueError, match="seeds = -2"):
        load_spec(good, ["seeds=-2"])


def test_changed_config_gives_new_hashes():
    a = {e.config_hash for e in expand(_spec())}
    b = {e.config_hash for e in expand(_spec(priors={"correct": 0.9, "incorrect": 0.2, "uniform": 0.5}))}
    c = {e.config_hash for e in expand(_spec(salt="v2"))}
    assert a != b and len(a & b) > 0  # only the episodes using priors.correct changed
    assert not (a & c)


# ------------------------------------------------------------------------------ running
def test_unknown_names_fail_before_anything_runs(tmp_path):
    calls = tmp_path / "calls"

    def never(params):  # pragma: no cover - must not be called
        calls.write_text("ran")
        return {}

    for kw, match in [({"planners": ["max-ttl", "nope"]}, r"unknown planner\(s\) \['nope'\]"),
                      ({"drivers": ["reckless"]}, r"unknown driver\(s\) \['reckless'\]")]:
        with EpisodeStore(tmp_path / "s.sqlite") as st:
            with pytest.raises(ValueError, match=match):
                run_sweep(_spec(**kw), st, episode_fn=never, workers=0, progress=False,
                          known_planners=PLANNERS, known_drivers=DRIVERS)
            assert len(st) == 0
    with EpisodeStore(tmp_path / "s.sqlite") as st:
        with pytest.raises(ValueError, match="not EpisodeConfig fields"):
            run_sweep(_spec(), st, episode_fn=never, workers=0, progress=False, known_fields={"planner"})
        with pytest.raises(ValueError, match="workers"):
            run_sweep(_spec(), st, episode_fn=never, workers=-1)
        with pytest.raises(ValueError, match="module:function|cannot import"):
            run_sweep(_spec(), st, episode_fn="no_such_module_xyz:f", workers=0)
    assert not calls.exists()


def test_failures_are_recorded_and_the_sweep_goes_on(tmp_path):
    spec = _spec(planners=["boom", "max-ttl"], seeds=1)
    report, snap = _run(spec, tmp_path / "s.sqlite", workers=0)
    assert report.total == report.ran == len(snap) == 2 * 2 * 2 * 3  # speeds x goals x planners x priors
    failed = [s for s in snap if s[3] == STATUS_FAILED]
    assert len(failed) == report.failed == len(snap) // 2
    assert all(s[1]["planner"] == "boom" and "planner boom raised" in s[5][0] for s in failed)
    assert all(s[4] is not None for s in snap if s[1]["planner"] == "max-ttl")


def test_process_pool_equals_inline_and_resume_skips_done(tmp_path, capsys):
    spec = _spec(planners=["safeguard-all", "max-ttl", "boom"])
    r0, inline = _run(spec, tmp_path / "a.sqlite", workers=0)
    r1, pooled = _run(spec, tmp_path / "b.sqlite", workers=2, progress=True)
    assert pooled == inline and r1.ran == r0.total
    err = capsys.readouterr().err
    assert f"{r0.total}/{r0.total}" in err and "ep/s" in err  # tqdm: done/total and rate
    r2, again = _run(spec, tmp_path / "b.sqlite", workers=2)
    assert r2.ran == 0 and r2.skipped == r0.total and again == pooled
    # more seeds: only the new ones run
    r3, more = _run(_spec(planners=["safeguard-all", "max-ttl", "boom"], seeds=3), tmp_path / "b.sqlite", workers=0)
    assert r3.skipped == r0.total and r3.ran == r0.total // 2


def test_retry_failed_reruns_only_failures(tmp_path):
    spec = _spec(planners=["boom", "max-ttl"], seeds=1)
    path = tmp_path / "s.sqlite"
    _run(spec, path, workers=0)
    report, _ = _run(spec, path, workers=0, retry_failed=True)
    assert report.ran == report.failed == 12 and report.skipped == 12


def test_worker_crash_is_recorded_and_the_pool_recovers(tmp_path):
    spec = _spec(planners=["crash", "max-ttl"], goals=["straight"], seeds=1,
                 levels={"robot_speed": {"slow": 2.0}})
    report, snap = _run(spec, tmp_path / "s.sqlite", workers=2)
    assert len(snap) == report.total == 6
    by_planner = {}
    for s in snap:
        by_planner.setdefault(s[1]["planner"], []).append(s)
    assert all(s[3] == STATUS_FAILED and "worker process died" in s[5][0] for s in by_planner["crash"])
    assert all(s[3] == "ok" for s in by_planner["max-ttl"])


def test_a_pool_broken_between_two_submits_retries_what_was_in_flight(monkeypatch):
    """A worker that dies after the last wait breaks the pool for the next submit: that episode never ran
    (back to the queue), those in flight become suspects run alone, and every episode is recorded once, ok
    (a fake pool: its third submit raises as a broken process pool does)."""
    import concurrent.futures as cf

    from contingency.sweep import executors

    eps = expand(_spec(planners=["max-ttl", "heuristic"], goals=["straight"], seeds=2))
    pools = []

    class BreaksOnce:
        def __init__(self, *a, **kw):
            self.submits = 0
            pools.append(self)

        def submit(self, fn, *args):
            self.submits += 1
            if len(pools) == 1 and self.submits == 3:
                raise cf.process.BrokenProcessPool("a child process terminated abruptly")
            fut = cf.Future()
            fut.set_result(fn(*args))
            return fut

        def shutdown(self, wait=True, cancel_futures=False):
            pass

    monkeypatch.setattr(executors.cf, "ProcessPoolExecutor", BreaksOnce)
    got = []
    executors._run_pool(fake_episode, (), eps, 2, lambda ep, res: got.append((id(ep), res[0])))
    assert sorted(got) == sorted((id(ep), "ok") for ep in eps) and len(pools) == 2


def test_killed_sweep_resumes_to_the_same_records(tmp_path):
    cfg = tmp_path / "k.toml"
    cfg.write_text(textwrap.dedent("""
        name = "kill"
        planners = ["safeguard-all", "max-ttl", "boom"]
        drivers = ["noisily-rational"]
        seeds = 2
        [levels.robot_speed]
        slow = 2.0
        [episode]
        delay_s = 0.15
    """))
    ref_path, run_path = tmp_path / "ref.sqlite", tmp_path / "run.sqlite"
    common = ["--config", str(cfg), "--episode-fn", f"{fake_episode.__module__}:fake_episode", "--no-progress"]
    assert main(common + ["--store", str(ref_path), "--workers", "2"]) == 1  # "boom" fails: stored, exit 1
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *sys.path])}
    cmd = [sys.executable, "-m", "contingency.sweep", *common, "--store", str(run_path), "--workers", "2"]
    proc = subprocess.Popen(cmd, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        n = 0
        while time.time() < deadline and proc.poll() is None:
            if run_path.exists():
                with EpisodeStore(run_path) as st:
                    n = len(st)
                if n >= 3:
                    break
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its own worker processes
        proc.wait()
    with EpisodeStore(ref_path) as st:
        ref = _snapshot(st)
    with EpisodeStore(run_path) as st:
        partial = _snapshot(st)
    assert 3 <= len(partial) < len(ref), "the kill must land part-way"
    assert all(p in ref for p in partial)  # what was stored before the kill is complete and correct
    assert main(common + ["--store", str(run_path), "--workers", "2"]) == 1  # the resumed "boom" episodes fail
    with EpisodeStore(run_path) as st:
        assert _snapshot(st) == ref


def test_dask_local_cluster_equals_process_pool(tmp_path):
    import distributed
    spec = _spec(planners=["safeguard-all", "heuristic", "boom"], seeds=1)
    _, pooled = _run(spec, tmp_path / "pool.sqlite", workers=2)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, silence_logs=40) as cluster:
        report, on_dask = _run(spec, tmp_path / "dask.sqlite", scheduler=cluster.scheduler_address)
    assert report.ran == len(pooled) and on_dask == pooled


def fake_warmup(params: dict) -> dict:
    """Appends the human speed it warmed to a file; raises for speed 9 (a failing analysis)."""
    with open(Path(params["marker_dir"]) / "warm.txt", "a") as f:
        f.write(f"{params['human_speed']}\n")
    if params["human_speed"] == 9.0:
        raise RuntimeError("analysis failed")
    return {}


@pytest.mark.parametrize("workers", [0, 2])
def test_warmup_runs_once_per_group_before_episodes(tmp_path, workers, capsys):
    spec = _spec(levels={"robot_speed": {"a": 0.0, "b": 5.0}, "human_speed": {"slow": 4.0, "bad": 9.0}},
                 seeds=1, episode={"marker_dir": str(tmp_path)})
    report, snap = _run(spec, tmp_path / "s.sqlite", workers=workers, warmup_fn=fake_warmup)
    assert sorted((tmp_path / "warm.txt").read_text().split()) == ["4.0", "9.0"]
    assert report.ran == len(snap) == report.total and report.failed == 0
    assert "warm-up failed: RuntimeError: analysis failed" in capsys.readouterr().err
    (tmp_path / "warm.txt").unlink()
    _run(spec, tmp_path / "s.sqlite", workers=workers, warmup_fn=fake_warmup)  # nothing to do: no warm-up
    assert not (tmp_path / "warm.txt").exists()


# ------------------------------------------------------------------------------ the real episode
@pytest.mark.slow
def test_tiny_real_sweep_is_deterministic_and_resumable(tmp_path):
    from contingency.episode.record import TIMING_FIELDS

    spec = SweepSpec.from_dict({
        "name": "tiny-real", "planners": ["safeguard-all", "max-ttl"], "drivers": ["noisily-rational"],
        "goals": ["left"], "priors": {"incorrect": 0.2}, "levels": {"robot_speed": {"fast": 5.0}},
        "seeds": 1, "episode": {"duration_s": 3.0},
    })
    with EpisodeStore(tmp_path / "x.sqlite") as st:  # the real registries, checked before anything runs
        with pytest.raises(ValueError, match=r"unknown planner\(s\) \['no-such-planner'\]"):
            run_sweep(dataclasses.replace(spec, planners=("no-such-planner",)), st, workers=0, progress=False)
        with pytest.raises(ValueError, match=r"unknown driver\(s\) \['reckless'\]"):
            run_sweep(dataclasses.replace(spec, drivers=("reckless",)), st, workers=0, progress=False)
        with pytest.raises(ValueError, match=r"\['horizon_typo'\] are not EpisodeConfig fields"):
            run_sweep(dataclasses.replace(spec, episode={"horizon_typo": 1}), st, workers=0, progress=False)
        assert len(st) == 0

    def strip(snap):
        return [(h, k, p, s, {f: v for f, v in (r or {}).items() if f not in TIMING_FIELDS}, e)
                for h, k, p, s, r, e in snap]

    with EpisodeStore(tmp_path / "a.sqlite") as st:
        report = run_sweep(spec, st, workers=0, progress=False)
        a = strip(_snapshot(st))
    assert report.ran == 2 and report.failed == 0, a
    for _h, key, params, status, rec, _e in a:
        assert status == "ok" and params["prior"] == pytest.approx(0.8 if key["prior"] == "incorrect" else 0.5)
        for f in ("collision", "min_distance_m", "goal_distance_m", "confidence_reached_s", "branch_time_s",
                  "fallbacks"):
            assert f in rec
    with EpisodeStore(tmp_path / "b.sqlite") as st:
        run_sweep(spec, st, workers=2, progress=False)
        assert strip(_snapshot(st)) == a
        assert run_sweep(spec, st, workers=2, progress=False).ran == 0


def test_real_registries_reject_unknown_names_before_running(tmp_path):
    from contingency.drivers.registry import available_drivers
    from contingency.planners import available_planners

    spec = _spec(planners=["no-such-planner"], drivers=[available_drivers()[0]])
    with EpisodeStore(tmp_path / "s.sqlite") as st:
        with pytest.raises(ValueError, match=r"unknown planner\(s\) \['no-such-planner'\]; registered"):
            run_sweep(spec, st, workers=0, progress=False)
        if available_planners():
            spec = _spec(planners=[available_planners()[0]], drivers=["reckless"])
            with pytest.raises(ValueError, match=r"unknown driver\(s\) \['reckless'\]"):
                run_sweep(spec, st, workers=0, progress=False)
        assert len(st) == 0


def test_plugin_imports_reach_the_workers(tmp_path):
    spec = _spec(planners=["max-ttl"], seeds=1, imports=["tests.helpers.plugin"])
    _, snap = _run(spec, tmp_path / "s.sqlite", workers=2, episode_fn=imports_probe)
    assert snap and all(s[4]["imported"] for s in snap)
    with pytest.raises(ValueError, match="cannot import plug-in module 'no_such_plugin_xyz'"):
        _run(_spec(imports=["no_such_plugin_xyz"]), tmp_path / "t.sqlite", workers=0)


@pytest.mark.slow
def test_real_planner_failures_are_recorded_and_the_sweep_goes_on(tmp_path):
    from contingency.planners import register_planner
    from contingency.planners.baselines import ConstantSpeedPlanner

    class RaisingPlanner(ConstantSpeedPlanner):
        def compute_plan(self, inp):
            raise RuntimeError("solver failed on purpose")

    def broken_factory():
        raise RuntimeError("planner construction failed on purpose")

    register_planner("test-raises-in-plan", RaisingPlanner, overwrite=True)
    register_planner("test-raises-at-build", broken_factory, overwrite=True)
    spec = SweepSpec.from_dict({
        "name": "failing", "planners": ["test-raises-at-build", "test-raises-in-plan", "safeguard-all"],
        "drivers": ["noisily-rational"], "goals": ["straight"], "priors": {"uniform": 0.5},
        "levels": {"robot_speed": {"fast": 5.0}}, "seeds": 1, "episode": {"duration_s": 1.0},
    })
    with EpisodeStore(tmp_path / "s.sqlite") as st:
        report = run_sweep(spec, st, workers=0, progress=False)  # inline: the test's registrations apply
        by = {e.key["planner"]: e for e in st.episodes()}
    assert report.ran == 3 and report.failed == 1
    assert not by["test-raises-at-build"].ok and "construction failed on purpose" in by["test-raises-at-build"].error
    in_plan = by["test-raises-in-plan"]  # the episode catches it per step: brake fallback, recorded
    assert in_plan.ok and in_plan.record["fallbacks"] > 0
    assert by["safeguard-all"].ok


def test_unreachable_scheduler_is_a_clear_error(tmp_path):
    import dask

    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        with pytest.raises(ValueError, match="cannot connect to a dask scheduler"):
            _run(_spec(seeds=1), tmp_path / "s.sqlite", scheduler="tcp://127.0.0.1:9")
