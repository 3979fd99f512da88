"""Signals: an interrupt is never a result, and a killed sweep leaves no process behind.

SIGINT/SIGTERM land *inside* a real CasADi/Ipopt solve (a timer thread signals this process a few ms
into a chosen solve): the sweep ends with :class:`SweepInterrupted`, only finished episodes are stored,
each identical to an uninterrupted run, and resuming gives the uninterrupted store. The orphan test
is one of the few that need a real process (SIGKILL of a sweep's main process).
"""
from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time

import pytest

from tests.helpers.bad_input import alive, children, cmdline, sweep_proc, wait_started
from contingency import cli, interrupts
from contingency.episode.record import TIMING_FIELDS
from contingency.sweep.store import EpisodeStore
from contingency.sweep import SweepInterrupted, SweepSpec, run_sweep

SPEC = {"name": "intr", "planners": ["safeguard-all"], "drivers": ["noisily-rational"], "goals": ["left"],
        "priors": {"incorrect": 0.2}, "levels": {"robot_speed": {"fast": 5.0}}, "seeds": 3,
        "episode": {"duration_s": 1.0, "execution": "receding"}}


def _snapshot(store: EpisodeStore) -> list[tuple]:
    return [(e.config_hash, e.key, e.status, {k: v for k, v in (e.record or {}).items() if k not in TIMING_FIELDS})
            for e in store.episodes()]


@pytest.fixture(autouse=True)
def _signals_delivered():
    """Each test starts with Python's own SIGINT handler and the default SIGTERM action, whatever the test
    runner inherited (a shell's background job, `cmd &`, starts with SIGINT ignored, and so would every
    interrupt these tests send); restored afterwards."""
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    yield
    for s, h in old.items():
        signal.signal(s, h)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    spec = SweepSpec.from_dict(SPEC)
    with EpisodeStore(tmp_path_factory.mktemp("ref") / "ref.sqlite") as st:
        run_sweep(spec, st, workers=0, progress=False)
        snap = _snapshot(st)
    assert len(snap) == 3 and all(s[2] == "ok" and not s[3]["planner_failures"] for s in snap)
    return spec, snap


def _signal_during_solve(monkeypatch, nth: int, sig: int, delay_s: float = 0.003) -> list[int]:
    """Signal this process ``delay_s`` into the ``nth`` call of any CasADi function of the planner."""
    from contingency.planners.contingency import nlp

    calls = [0]
    real = nlp._Evaluator.__call__

    def call(self, **kw):
        calls[0] += 1
        if calls[0] == nth:
            threading.Timer(delay_s, os.kill, (os.getpid(), sig)).start()
        return real(self, **kw)

    monkeypatch.setattr(nlp._Evaluator, "__call__", call)
    return calls


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_inline_sweep_interrupted_mid_solve_stores_only_finished_episodes(tmp_path, monkeypatch, reference, sig):
    spec, ref = reference
    calls = _signal_during_solve(monkeypatch, nth=14, sig=sig)  # episode 2 of 3 (each ~ 10 CasADi calls)
    store = tmp_path / "s.sqlite"
    with EpisodeStore(store) as st:
        with pytest.raises(SweepInterrupted) as e:
            run_sweep(spec, st, workers=0, progress=False)
        partial = _snapshot(st)
    assert calls[0] >= 14
    assert str(e.value) == f"interrupted; {len(partial)} episodes stored, run again to resume"
    assert 1 <= len(partial) < 3 and all(p in ref for p in partial), partial  # never a planner failure
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handlers restored
    assert interrupts.requested() is None  # no stale interrupt outlives the run
    monkeypatch.undo()
    with EpisodeStore(store) as st:
        report = run_sweep(spec, st, workers=0, progress=False)
        assert report.skipped == len(partial) and _snapshot(st) == ref


def test_a_pool_sweep_whose_workers_get_sigint_mid_solve_is_interrupted(tmp_path, reference):
    spec, ref = reference
    spec = SweepSpec.from_dict({**SPEC, "seeds": 6})
    store = tmp_path / "s.sqlite"
    fired = []

    def record(*a, real=EpisodeStore.put, **kw):  # the first stored episode: Ctrl-C to the workers, mid-solve
        real(*a, **kw)
        if not fired:
            fired.append(1)
            threading.Timer(0.3, lambda: [os.kill(p.pid, signal.SIGINT) for p in multiprocessing.active_children()
                                          if "Process" in p.name or "SpawnProcess" in p.name]).start()

    with EpisodeStore(store) as st:
        st.put = record.__get__(st)
        with pytest.raises(SweepInterrupted):
            run_sweep(spec, st, workers=1, progress=False)
        partial = _snapshot(st)
    assert fired and 1 <= len(partial) < 6
    assert all(p[2] == "ok" and not p[3]["planner_failures"] for p in partial), partial
    assert [p for p in partial if p[0] in {r[0] for r in ref}] == [p for p in ref if p[0] in {q[0] for q in partial}]


def test_contingency_run_interrupted_mid_solve_is_one_line_and_exit_130(monkeypatch, capsys):
    _signal_during_solve(monkeypatch, nth=6, sig=signal.SIGINT)
    rc = cli.main(["run", "--planner", "safeguard-all", "--goal", "left", "--prior", "0.2", "--driver",
                   "noisily-rational", "--seed", "0", "--duration", "2", "--json"])
    out, err = capsys.readouterr()
    assert rc == 130 and out == ""
    assert err.strip() == "interrupted; the episode was not finished and nothing was recorded", err


def test_a_sigkilled_sweep_leaves_no_worker_behind(tmp_path):
    proc = sweep_proc(tmp_path, tmp_path / "s.sqlite", delay=60.0)
    kids: list[int] = []
    try:
        wait_started(proc, tmp_path, 2)  # both workers inside their (60 s) episodes
        kids = children(proc.pid)  # the workers and the resource tracker
        assert len(kids) >= 3, [cmdline(k) for k in kids]
        proc.kill()  # SIGKILL: no handler runs in the main process
        proc.wait(10)
        t0 = time.time()
        while time.time() - t0 < 5.0 and any(alive(k) for k in kids):
            time.sleep(0.05)
        assert not any(alive(k) for k in kids), [cmdline(k) for k in kids if alive(k)]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for k in kids:  # orphans (if the test failed) belong to init now: end them by their ids
            if alive(k) and "multiprocessing" in cmdline(k):
                os.kill(k, signal.SIGKILL)


def test_a_dask_sweep_interrupted_stores_only_finished_episodes(tmp_path):
    import distributed

    from tests.helpers.bad_input import FAKE_FN

    spec = SweepSpec.from_dict({"name": "dask-intr", "planners": ["a", "b"], "drivers": ["d"], "goals": ["left"],
                                "priors": {"uniform": 0.5}, "seeds": 6, "episode": {"delay_s": 0.3}})
    with EpisodeStore(tmp_path / "ref.sqlite") as st:
        run_sweep(spec, st, workers=0, episode_fn=FAKE_FN, progress=False)
        ref = _snapshot(st)
    fired = []

    def record(*a, real=EpisodeStore.put, **kw):
        real(*a, **kw)
        if not fired:  # Ctrl-C to the main process after the first stored episode
            fired.append(1)
            threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGINT)).start()

    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None,
                                  silence_logs=40) as cluster:
        with EpisodeStore(tmp_path / "s.sqlite") as st:
            st.put = record.__get__(st)
            with pytest.raises(SweepInterrupted) as e:
                run_sweep(spec, st, scheduler=cluster.scheduler_address, episode_fn=FAKE_FN, progress=False)
            partial = _snapshot(st)
    assert e.value.stored == len(partial) and 1 <= len(partial) < len(ref)
    assert all(p in ref for p in partial)


def test_a_cold_reach_ttl_interrupted_is_one_line_and_leaves_no_partial_cache(tmp_path, monkeypatch, capsys):
    from reach.cli import main as reach_main
    from reach.scenarios import intersection

    monkeypatch.setenv("REACH_CACHE_DIR", str(tmp_path / "cache"))
    real = intersection.IntersectionModel.solve

    def solve(self, *a, **k):  # Ctrl-C while the (cold) analysis runs
        threading.Timer(0.01, os.kill, (os.getpid(), signal.SIGINT)).start()
        sol = real(self, *a, **k)
        time.sleep(1.0)  # the signal lands here at the latest
        return sol

    monkeypatch.setattr(intersection.IntersectionModel, "solve", solve)
    monkeypatch.setattr(intersection, "preset_config", lambda preset, _real=intersection.preset_config, **kw:
                        _real(preset, **{"n_xy": (12, 12), "n_heading": 8, "steps": 6, **kw}))
    rc = reach_main(["ttl", "intersection", "--prior", "0.5"])
    out, err = capsys.readouterr()
    assert rc == 130 and out == ""
    assert err.strip() == "reach: interrupted; nothing partial was cached, run again to resume", err
    assert not list((tmp_path / "cache").glob("*.tmp"))


def test_interrupts_in_disguise_are_recognised():
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as ki:
            raise SystemError("<built-in function _function_buffer_eval> returned a result with an exception set") from ki
    except SystemError as e:
        assert interrupts.is_interrupt(e)
    assert interrupts.is_interrupt(status="User_Requested_Stop")
    assert not interrupts.is_interrupt(ValueError("x")) and not interrupts.is_interrupt(status="Solve_Succeeded")
    interrupts.note(signal.SIGTERM)
    try:
        assert interrupts.is_interrupt(RuntimeError("anything")) and interrupts.requested() == signal.SIGTERM
        with pytest.raises(interrupts.Interrupted):
            interrupts.check()
    finally:
        interrupts.clear()
        import sys

        if isinstance(sys.stderr, interrupts._DropCasadiInterruptWarnings):
            sys.stderr = sys.stderr._stream


def test_a_solve_stopped_by_the_user_is_an_interrupt_not_a_fallback(tmp_path):
    import tests.helpers.bad_input_plugins  # noqa: F401

    spec = SweepSpec.from_dict({"name": "stopped", "planners": ["bi-stopped"], "prior_independent": ["bi-stopped"],
                                "drivers": ["noisily-rational"], "goals": ["left"], "imports": ["tests.helpers.bad_input_plugins"],
                                "episode": {"duration_s": 0.4}})
    with EpisodeStore(tmp_path / "s.sqlite") as st:
        with pytest.raises(SweepInterrupted) as e:
            run_sweep(spec, st, workers=0, progress=False)
        assert len(st) == 0 and e.value.stored == 0
