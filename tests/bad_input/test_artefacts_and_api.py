"""Bad stored artefacts, outputs, Python API calls, planner plug-ins and the gymnasium env, in process.

Rules: a stored file that does not answer for the request (swapped, edited, truncated) is recomputed
with a warning (caches) or refused naming both sides (``Solution.load``), never used; ``--no-cache``
writes nothing; JSON output is strict (NaN/inf as ``null``); missing numbers print ``-``; API misuse
is a ``ValueError`` naming the argument; a plug-in planner's exception, ``SystemExit`` included, is
recorded as that episode's failure with the planner's name, and a factory that returns no planner is
refused before the sweep starts.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest

import reach
from tests.helpers.bad_input import FAKE_FN, assert_refused, digest, listing, run_main
from contingency import cli
from contingency.sweep.store import EpisodeStore, StoreError
from reach.cli import main as reach_main
from reach.scenarios import intersection
from reach.solve import Solution, SolutionFileError

from tests.helpers.systems import chain_system

SMALL = dict(n_xy=(12, 12), n_heading=8, steps=6)  # a small reference-preset analysis: ~0.5 s cold


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("REACH_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _model(**kw):
    return intersection.IntersectionModel(intersection.preset_config("reference", **{**SMALL, **kw}))


# --------------------------------------------------------------------------------------- Q-table cache
@pytest.mark.parametrize("damage", ["another configuration", "edited values", "truncated", "not an npz",
                                    "no metadata", "checksum removed"])
def test_a_q_table_cache_entry_that_does_not_answer_is_recomputed(cache, damage):
    ref = _model().human.q.copy()
    entry = next(cache.glob("intersection-Q-*.npz"))
    if damage == "another configuration":  # same shape, another human speed
        other = _model(speed=1.0)
        other_entry = [f for f in cache.glob("intersection-Q-*.npz") if f != entry][0]
        assert other.human.q.shape == ref.shape and not np.array_equal(other.human.q, ref)
        shutil.copy(other_entry, entry)
        needle = "computed for another configuration"
    elif damage in ("edited values", "checksum removed", "no metadata"):
        with np.load(entry) as d:
            q, meta = d["q"].copy(), json.loads(str(d["meta"]))
        if damage == "edited values":
            q[0, 0, 0] += 1.0
            needle = "does not match its checksum"
        elif damage == "checksum removed":
            meta.pop("sha256")
            needle = "does not match its checksum"
        with open(entry, "wb") as fh:
            if damage == "no metadata":
                np.savez(fh, q=q)
                needle = "lacks the table or its metadata"
            else:
                np.savez(fh, q=q, meta=np.array(json.dumps(meta)))
    elif damage == "truncated":
        entry.write_bytes(entry.read_bytes()[:200])
        needle = "damaged"
    else:
        entry.write_bytes(b"not a numpy file")
        needle = "damaged"
    with pytest.warns(UserWarning, match=needle):
        again = _model()
    assert np.array_equal(again.human.q, ref)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # rewritten: good again
        assert np.array_equal(_model().human.q, ref)


def test_no_cache_reads_and_writes_nothing(cache):
    m = intersection.IntersectionModel(intersection.preset_config("reference", **SMALL), cache=False)
    m.solve(0, cache=False)
    assert not cache.exists() or listing(cache) == []
    m2 = intersection.build_model("reference", cache=False, **SMALL)
    assert np.array_equal(m2.human.q, m.human.q)
    assert not cache.exists() or listing(cache) == []


def test_reach_ttl_no_cache_writes_nothing(cache, capsys, monkeypatch):
    monkeypatch.setattr(intersection, "preset_config",
                        lambda preset, _real=intersection.preset_config, **kw: _real(preset, **{**SMALL, **kw}))
    rc, out, err = run_main(reach_main, ["ttl", "intersection", "--no-cache", "--json", "--prior", "0.5"], capsys)
    assert rc == 0, err
    json.loads(out, parse_constant=lambda c: pytest.fail(f"non-strict JSON token {c}"))
    assert not cache.exists() or listing(cache) == []


# --------------------------------------------------------------------------------------- Solution files
def _saved(tmp_path):
    system, grid = chain_system()
    q = reach.Query(reach.BeliefTarget(0, 0.9), reach.AllControls(), "max")
    sol = reach.solve(system, grid, q, 6, config={"goal": 0})
    path = tmp_path / "s.npz"
    sol.save(path)
    return sol, system, q, path


def test_a_solution_whose_values_were_overwritten_is_refused(tmp_path):
    sol, system, q, path = _saved(tmp_path)
    with np.load(path) as d:
        meta = str(d["meta"])
    with open(path, "wb") as fh:  # the meta (and its configuration hash) intact, the values replaced
        np.savez(fh, values=np.zeros_like(sol.values), meta=np.array(meta))
    with pytest.raises(SolutionFileError, match="its values do not match their checksum"):
        Solution.load(path, system, q)


@pytest.mark.parametrize("other", [
    reach.Query(reach.BeliefTarget(1, 0.9), reach.AllControls(), "max"),
    reach.Query(reach.BeliefTarget(0, 0.8), reach.AllControls(), "max"),
    reach.Query(reach.BeliefTarget(0, 0.9), reach.LikelyControls(0, 0.27), "max"),
])
def test_a_solution_loaded_for_another_query_is_refused_naming_both(tmp_path, other):
    _sol, system, q, path = _saved(tmp_path)
    assert Solution.load(path, system, q).query is q
    with pytest.raises(ValueError) as e:
        Solution.load(path, system, other)
    msg = str(e.value)
    assert "stored query does not match the requested one" in msg
    stored, wanted = q.describe(), other.describe()
    part = "target" if stored["target"] != wanted["target"] else "controls"
    key = next(k for k in sorted(set(stored[part]) | set(wanted[part])) if stored[part].get(k) != wanted[part].get(k))
    assert f"query.{part}.{key}: stored {json.dumps(stored[part].get(key))}, requested " \
           f"{json.dumps(wanted[part].get(key))}" in msg, msg


def test_a_solution_loaded_with_another_expect_names_both(tmp_path):
    _sol, system, q, path = _saved(tmp_path)
    with pytest.raises(ValueError, match=r"stored user does not match the requested one \(user.goal: stored 0, requested 1\)"):
        Solution.load(path, system, q, expect={"user": {"goal": 1}})


def test_a_solution_without_a_values_checksum_is_refused(tmp_path):
    sol, system, q, path = _saved(tmp_path)
    with np.load(path) as d:
        meta = json.loads(str(d["meta"]))
    meta.pop("values_sha256")
    with open(path, "wb") as fh:
        np.savez(fh, values=sol.values, meta=np.array(json.dumps(meta)))
    with pytest.raises(SolutionFileError, match="no checksum of its values"):
        Solution.load(path, system, q)


def test_belief_target_at_confidence_zero_is_reached_at_once_on_grid_and_exactly(tmp_path):
    system, grid = chain_system()  # log-odds learner
    z = np.array([[4.0, 0.0]])
    for hyp in (0, 1):
        q = reach.Query(reach.BeliefTarget(hyp, 0.0), reach.AllControls(), "max")
        grid_ttl = reach.solve(system, grid, q, 4).ttl(z)[0]
        exact_ttl = reach.exact_ttl(system, q, z, 4, 1e-4)[0]
        assert grid_ttl == exact_ttl == 0.0
        q1 = reach.Query(reach.BeliefTarget(hyp, 1.0), reach.AllControls(), "max")
        assert math.isinf(reach.solve(system, grid, q1, 4).ttl(z)[0]) and math.isinf(reach.exact_ttl(system, q1, z, 4, 1e-4)[0])


# ------------------------------------------------------------------------------------- sizes (API)
@pytest.mark.parametrize("overrides, needle", [
    ({"n_xy": (5000, 5000)}, "intersection grid (n_xy, n_heading, n_belief)"),
    ({"n_belief": 10_000_000}, "more than the limit of 500,000,000"),
    ({"q_n_xy": (20000, 20000), "q_n_heading": 72}, "Q-table grid"),
])
def test_a_grid_too_large_is_refused_before_allocation(cache, overrides, needle):
    with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        _model(**overrides)
    assert not cache.exists() or listing(cache) == []


def test_a_grid_object_too_large_is_refused():
    ax = reach.Axis(0.0, 1.0, 100_000)
    with pytest.raises(ValueError, match="GB per float32 value layer"):
        reach.Grid.from_axes([ax, ax], [reach.Axis(0.0, 1.0, 100)])


# ------------------------------------------------------------------------------------------ stores
def _unprivileged(fn) -> tuple[int, str]:
    """Run ``fn()`` (returns a string) as an unprivileged user in a forked child (root ignores file
    modes); (0, its string) or (1, the exception's text)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        code = 1
        try:
            os.close(r)
            if os.geteuid() == 0:
                os.setgid(65534)
                os.setuid(65534)
            msg = fn()
            code = 0
        except BaseException as e:  # noqa: BLE001
            msg = f"{type(e).__name__}: {e}"
        os.write(w, str(msg).encode()[:4000])
        os._exit(code)
    os.close(w)
    with os.fdopen(r) as fh:
        msg = fh.read()
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status), msg


def test_a_read_only_store_is_refused_before_the_first_episode():
    folder = Path(tempfile.mkdtemp(prefix="bad-input-ro-"))
    try:
        os.chmod(folder, 0o755)
        store = folder / "s.sqlite"
        with EpisodeStore(store) as st:
            st.put("h", {"k": 1}, {"p": 1}, "ok", {"r": 1})
        con = __import__("sqlite3").connect(store)
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        con.close()
        for side in (folder / "s.sqlite-wal", folder / "s.sqlite-shm"):
            side.unlink(missing_ok=True)
        os.chmod(store, 0o444)
        before = digest(store)

        def open_it():
            EpisodeStore(store)
            return "opened"

        code, msg = _unprivileged(open_it)
        assert code == 1 and "StoreError" in msg and "cannot be written" in msg and str(store) in msg, msg

        def table():
            import io
            import sys

            sys.stderr = io.StringIO()
            rc = cli.main(["table", "--quick", "--no-progress", "--workers", "0", "--episode-fn", FAKE_FN,
                           "--store", str(store), "--out", str(folder / "out")])
            return f"{rc}|{sys.stderr.getvalue()}"

        code, msg = _unprivileged(table)
        rc, err = msg.split("|", 1)
        assert code == 0 and rc == "2", msg
        assert_refused(int(rc), err, "cannot be written", str(store))
        assert digest(store) == before and not (folder / "out").exists()
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def test_a_store_held_by_another_sweep_is_refused(tmp_path, capsys):
    store = tmp_path / "s.sqlite"
    with EpisodeStore(store) as holder:
        holder.lock()
        rc, out, err = run_main(cli.main, ["table", "--quick", "--no-progress", "--workers", "0", "--episode-fn",
                                           FAKE_FN, "--store", str(store), "--out", str(tmp_path / "out")], capsys)
        assert_refused(rc, err, "in use by another sweep")
        assert len(holder) == 0


def test_from_store_without_a_store_is_refused(tmp_path, capsys):
    rc, _, err = run_main(cli.main, ["table", "--quick", "--from-store", "--out", str(tmp_path / "o")], capsys)
    assert_refused(rc, err, "--from-store: no store at")
    assert listing(tmp_path) == []


def test_a_record_holding_nan_gives_strict_json_and_dashes(tmp_path, capsys):
    cfg = tmp_path / "nan.toml"
    cfg.write_text('name = "nan"\nplanners = ["nan"]\ndrivers = ["x"]\ngoals = ["left"]\n[priors]\nuniform = 0.5\n')
    args = ["table", "--config", str(cfg), "--no-progress", "--workers", "0", "--episode-fn", FAKE_FN,
            "--out", str(tmp_path / "out")]
    rc, out, err = run_main(cli.main, args, capsys)
    assert rc == 0, err
    for argv in (args + ["--json"], args + ["--from-store", "--json"]):
        rc, out, err = run_main(cli.main, argv, capsys)
        assert rc == 0, err
        table = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-strict JSON token {c}"))
        assert table["rows"][0]["safety_mean_m"] is None
    saved = (tmp_path / "out" / "table.json").read_text()
    assert "NaN" not in saved and json.loads(saved)["rows"][0]["safety_mean_m"] is None
    rc, out, err = run_main(cli.main, args + ["--from-store"], capsys)
    assert rc == 0 and "| - |" in out.replace("  ", " "), out


def test_text_output_of_missing_values_prints_a_dash():
    from contingency.paper.table import paper_markdown
    from contingency.report.table import _ms

    assert _ms(1.0, None) == "1.00 m (-)" and _ms(None, None) == "-" and _ms(float("nan"), 1.0) == "-"
    row = {k: None for k in ("efficiency_mean_m", "efficiency_std_m", "paper_efficiency_mean_m",
                             "paper_efficiency_std_m", "efficiency_diff_paper_std", "safety_mean_m", "safety_std_m",
                             "paper_safety_mean_m", "paper_safety_std_m", "safety_diff_paper_std",
                             "footprint_safety_mean_m", "footprint_safety_std_m", "plan_ms_median")}
    row.update(planner="spline-search", branch_policy="max-ttl", prior="uniform", episodes=1, collisions=0,
               efficiency_mean_m=1.0, safety_mean_m=0.5)
    comp = [{"planner": "p", "episodes": 1, "plan_ms_median": None, "plan_ms_p95": None, "efficiency_mean_m": 1.0,
             "safety_mean_m": 0.5, "collision_rate": 0.0}]
    md = paper_markdown({"rows": [row], "planner_comparison": comp})
    assert "1.00 (-)" in md and "| - | - |" in md


def test_reach_validate_text_output_with_every_sample_undetermined(cache, capsys, monkeypatch):
    import sys

    validate = sys.modules["reach.validate"]
    from reach.exact import FrontierBudgetExceeded

    def over_budget(*a, **k):  # what --max-nodes 1 does on the full reference grid: every sample undetermined
        raise FrontierBudgetExceeded("frontier of 2 states > max_nodes 1")

    monkeypatch.setattr(validate, "exact_ttl_steps", over_budget)
    monkeypatch.setattr(intersection, "preset_config",
                        lambda preset, _real=intersection.preset_config, **kw: _real(preset, **{**SMALL, **kw}))
    rc, out, err = run_main(reach_main, ["validate", "intersection", "--max-nodes", "1", "--samples", "3",
                                             "--goal", "g1"], capsys)
    assert rc == 0, err
    assert "equal -, within one step -, optimistic by >= 2 -" in out, out
    rc, out, err = run_main(reach_main, ["validate", "intersection", "--max-nodes", "1", "--samples", "3",
                                             "--goal", "g1", "--json"], capsys)
    assert rc == 0 and json.loads(out)["exact_equal"] is None


def test_reach_validate_out_is_checked_before_the_computation(cache, capsys, monkeypatch, tmp_path):
    def never(*a, **k):
        raise AssertionError("solved before --out was checked")

    monkeypatch.setattr(intersection.IntersectionModel, "solve", never)
    rc, _, err = run_main(reach_main, ["validate", "intersection", "--out", "/proc/no-such-folder/v"], capsys)
    assert_refused(rc, err, "--out /proc/no-such-folder/v", prefix="reach: error: ")


# ------------------------------------------------------------------------------------------ Python API
@pytest.mark.parametrize("field, value, needle", [
    ("duration_s", float("nan"), "duration_s"),
    ("duration_s", "long", "duration_s"),
    ("goal", "up", "goal must be one of"),
    ("scene", "moon", "scene"),
    ("execution", "later", "execution must be one of"),
    ("belief0", (0.5, 0.6), "belief0 must be 2 probabilities"),
    ("belief0", (0.5,), "belief0"),
    ("belief0", ("a", "b"), "belief0"),
    ("planner_options", 3, "planner_options must be a mapping or (name, value) pairs"),
    ("robot_start", (0.0, 1.0), "robot_start must be None or a finite"),
    ("human_start", (0.0, float("inf"), 1.0), "human_start"),
    ("threshold", 1.5, "threshold"),
    ("confidence", 0.0, "confidence"),
    ("background_cars", -1, "background_cars"),
    ("goals", ("left", "straight", "up"), "goals must be"),
])
def test_episode_config_names_the_field(field, value, needle):
    from contingency.episode.config import EpisodeConfig

    with pytest.raises(ValueError) as e:
        EpisodeConfig(**{field: value})
    assert needle in str(e.value)


@pytest.mark.parametrize("kw, needle", [
    ({"time_s": -1.0}, "time_s must be finite and >= 0"),
    ({"time_s": float("nan")}, "time_s"),
    ({"robot_state": [0.0, 0.0, 0.0]}, "robot_state must have shape (4,)"),
    ({"robot_state": [0.0, 0.0, 0.0, float("nan")]}, "robot_state must be finite"),
    ({"robot_state": [0.0, 0.0, 0.0, -3.0]}, "robot_state speed must be in [0, 40.0] m/s"),
    ({"robot_state": [1e9, 0.0, 0.0, 3.0]}, "robot_state position"),
    ({"human_history": [[0.0, 0.0]]}, "human_history must have shape (k, 3)"),
    ({"belief": [0.5, 0.6]}, "belief must be probabilities in [0, 1] summing to 1"),
    ({"belief": [1.5, -0.5]}, "belief must be probabilities"),
    ({"branch_time_s": -1.0}, "branch_time_s must be >= 0"),
])
def test_planner_input_names_the_field(kw, needle):
    from contingency.planners.base import PlannerInput

    base = dict(time_s=0.0, robot_state=[0.0, 0.0, 0.0, 3.0], human_history=[[0.0, -20.0, 1.57]], belief=[0.5, 0.5])
    with pytest.raises(ValueError) as e:
        PlannerInput(**{**base, **kw})
    assert needle in str(e.value)


@pytest.mark.parametrize("call, needle", [
    (lambda: reach.BeliefTarget(0, 1.5), "confidence must lie in [0, 1]"),
    (lambda: reach.Axis(0.0, 1.0, 1), "n must be an integer >= 2"),
    (lambda: reach.Axis(1.0, 0.0, 5), "empty or inverted axis"),
    (lambda: reach.Axis(0.0, float("inf"), 5), "bounds must be finite"),
    (lambda: reach.Query(reach.BeliefTarget(0, 0.9), reach.AllControls(), "median"), "strategy"),
    (lambda: intersection.preset_config("moon"), "preset"),
    (lambda: intersection.preset_config("reference", steps=0), "steps (horizon) must be a positive integer"),
])
def test_reach_api_names_the_argument(call, needle):
    with pytest.raises(ValueError) as e:
        call()
    assert needle in str(e.value)


@pytest.mark.parametrize("workers", [-1, True, 1.5])
def test_run_sweep_refuses_bad_workers(tmp_path, workers):
    from contingency.sweep import SweepSpec, run_sweep

    spec = SweepSpec.from_dict({"name": "w", "planners": ["a"], "drivers": ["d"]})
    with EpisodeStore(tmp_path / "s.sqlite") as st:
        with pytest.raises(ValueError, match="workers must be an integer >= 0"):
            run_sweep(spec, st, workers=workers, episode_fn=FAKE_FN, progress=False)
        assert len(st) == 0


def test_sweep_spec_size_is_refused_from_the_api_too():
    from contingency.sweep import MAX_EPISODES, SweepSpec

    raw = {"name": "big", "planners": ["a"], "drivers": ["d"], "seeds": MAX_EPISODES}
    with pytest.raises(ValueError, match=r"more than the limit of 100,000; pass --max-episodes 600000"):
        SweepSpec.from_dict(raw)
    assert len(SweepSpec.from_dict(raw, max_episodes=600_000).seeds) == MAX_EPISODES


# --------------------------------------------------------------------------------------- planner registry
@pytest.mark.parametrize("call, needle", [
    (lambda r: r.register_planner("", lambda: None), "planner name must be a non-empty string"),
    (lambda r: r.register_planner("x-bad", 3), "must be callable"),
    (lambda r: r.register_planner("heuristic", lambda: None), "is already registered"),
    (lambda r: r.make_planner("nope"), "unknown planner 'nope'"),
    (lambda r: r.make_planner("constant-speed", horizon=3), "accepted keywords"),
    (lambda r: r.make_planner("bi-int"), "its factory returned int, not a Planner"),
    (lambda r: r.make_planner("bi-none"), "its factory returned NoneType, not a Planner"),
])
def test_planner_registry_misuse(call, needle):
    import tests.helpers.bad_input_plugins  # noqa: F401 - registers the bi-* planners
    from contingency.planners import registry

    with pytest.raises(ValueError) as e:
        call(registry)
    assert needle in str(e.value)


def _plugin_sweep(tmp_path, planner: str, **episode) -> list[str]:
    cfg = tmp_path / "plug.toml"
    ep = "\n".join(f"{k} = {json.dumps(v)}" for k, v in {"duration_s": 0.4, **episode}.items())
    cfg.write_text(f'name = "plug"\nplanners = ["{planner}"]\ndrivers = ["noisily-rational"]\ngoals = ["left"]\n'
                   f'imports = ["tests.helpers.bad_input_plugins"]\nprior_independent = ["{planner}"]\n[episode]\n{ep}\n')
    return ["table", "--config", str(cfg), "--no-progress", "--workers", "0", "--out", str(tmp_path / "out")]


@pytest.mark.parametrize("planner", ["bi-int", "bi-none"])
def test_a_plugin_factory_returning_no_planner_is_refused_at_start(tmp_path, capsys, planner):
    rc, out, err = run_main(cli.main, _plugin_sweep(tmp_path, planner), capsys)
    assert_refused(rc, err, f"planner {planner!r}: its factory returned", "nothing was run")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("planner, needle", [("bi-exit", "SystemExit: planner 'bi-exit' raised SystemExit(3)"),
                                             ("bi-raise", "KeyError: 'no such lane'")])
def test_a_plugin_planner_that_raises_or_exits_is_a_recorded_failure(tmp_path, capsys, planner, needle):
    rc, out, err = run_main(cli.main, _plugin_sweep(tmp_path, planner), capsys)
    assert rc == 0, err
    with EpisodeStore(tmp_path / "out" / "episodes.sqlite", read_only=True) as st:
        (ep,) = st.episodes()
    assert ep.status == "ok" and ep.record["planner_failures"], ep
    assert ep.record["planner_failures"][0]["error"] == needle


def test_a_plugin_factory_calling_sys_exit_is_a_failed_episode_naming_the_planner(tmp_path, capsys):
    rc, out, err = run_main(cli.main, _plugin_sweep(tmp_path, "bi-exit-factory"), capsys)
    assert rc in (0, 1), err  # the table reports a sweep with only failures
    with EpisodeStore(tmp_path / "out" / "episodes.sqlite", read_only=True) as st:
        (ep,) = st.episodes()
    assert ep.status == "failed" and ep.error.startswith(
        "SystemExit: 4 (raised while running planner 'bi-exit-factory')"), ep.error


def test_an_episode_function_calling_sys_exit_is_a_failed_episode(tmp_path):
    from contingency.sweep import SweepSpec, run_sweep

    spec = SweepSpec.from_dict({"name": "x", "planners": ["exit", "ok"], "drivers": ["d"], "goals": ["left"],
                                "priors": {"uniform": 0.5}})
    with EpisodeStore(tmp_path / "s.sqlite") as st:
        report = run_sweep(spec, st, workers=0, episode_fn=FAKE_FN, progress=False)
        status = {e.key["planner"]: (e.status, (e.error or "").splitlines()[:1]) for e in st.episodes()}
    assert report.ran == 2 and report.failed == 1
    assert status == {"exit": ("failed", ["SystemExit: 3 (raised while running planner 'exit')"]), "ok": ("ok", [])}


def test_contingency_run_with_bad_planner_options_module_is_refused(capsys, monkeypatch):
    import tests.helpers.bad_input_plugins  # noqa: F401
    import contingency.episode.run as episode

    monkeypatch.setattr(episode, "run_episode", lambda *a, **k: pytest.fail("ran"))
    rc, _, err = run_main(cli.main, ["run", "--planner", "bi-int", "--goal", "left", "--prior", "0.5", "--driver",
                                     "noisily-rational", "--seed", "0"], capsys)
    assert_refused(rc, err, "its factory returned int")


# ---------------------------------------------------------------------------------------- gymnasium env
@pytest.fixture(scope="module")
def env():
    from contingency.gym_env import IntersectionEnv

    e = IntersectionEnv(goal="left", duration_s=1.0)
    e.reset(seed=0)
    return e


@pytest.mark.parametrize("action", [[float("nan"), 0.0], [0.0, float("inf")], [0.0], [0.0, 0.0, 0.0], "fast",
                                    None, [[0.0, 0.0], [0.0, 0.0]], [0.5 + 1j, 0.0], np.array([0.1j, 0.2]),
                                    ["0.1", "0.2"], [object(), 0.0]])
def test_gym_env_refuses_bad_actions(env, action):
    t = env.world.time_s
    with pytest.raises(ValueError, match="action must be 2 finite numbers"):
        env.step(action)
    assert env.world.time_s == t  # nothing advanced


@pytest.mark.parametrize("kw, needle", [
    ({"goal": "up"}, "goal must be one of"),
    ({"prior": 0.0}, "prior must lie in the open interval (0, 1)"),
    ({"prior": "half"}, "prior must lie in the open interval"),
    ({"prior": True}, "prior must lie in the open interval"),
    ({"driver": "reckless"}, "unknown driver 'reckless'"),
    ({"duration_s": 0}, "duration_s must be in (0, 120] s"),
    ({"duration_s": "long"}, "duration_s must be in (0, 120] s"),
    ({"render_mode": "human"}, "render_mode must be one of"),
])
def test_gym_env_constructor_names_the_argument(env, kw, needle):
    from contingency.gym_env import IntersectionEnv

    with pytest.raises(ValueError) as e:
        IntersectionEnv(model=env.model, **kw)
    assert needle in str(e.value)


def test_gym_env_step_before_reset(env):
    from contingency.gym_env import IntersectionEnv

    with pytest.raises(RuntimeError, match=r"reset\(\) must be called before step\(\)"):
        IntersectionEnv(model=env.model).step([0.0, 0.0])
    with pytest.raises(RuntimeError, match=r"reset\(\) must be called before render\(\)"):
        IntersectionEnv(model=env.model, render_mode="rgb_array").render()


# --------------------------------------------------------------------------------------- margin files
def _margin(tmp_path):
    system, grid = chain_system()
    q = reach.Query(reach.BeliefTarget(0, 0.85), reach.LikelyControls(0, 0.3), "max")
    path = tmp_path / "margin.npz"
    reach.solve_margin(system, grid.state_axes, q, 5).save(path)
    return path, q, reach.Query(reach.BeliefTarget(0, 0.9), reach.LikelyControls(0, 0.3), "max")


@pytest.mark.parametrize("damage", ["edited array", "another query", "truncated", "no checksums"])
def test_margin_files_that_do_not_answer_are_refused(tmp_path, damage):
    """(The same checks of the three-goal first-hit files: tests/reach/test_compact.py.)"""
    path, q, other = _margin(tmp_path)
    reach.MarginSolution.load(path, query=q)  # the honest file loads
    ask = q
    if damage in ("edited array", "no checksums"):
        with np.load(path) as d:
            arrays = {k: d[k].copy() for k in d.files}
        if damage == "edited array":
            arrays["values"].flat[0] += 1
            needle = "arrays do not match their checksums"
        else:
            meta = json.loads(str(arrays["meta"]))
            meta.pop("array_sha256")
            arrays["meta"] = np.array(json.dumps(meta))
            needle = "older format"
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)
    elif damage == "another query":
        ask, needle = other, "stored query does not match the requested one (query.target.confidence: stored 0.85"
    else:
        path.write_bytes(path.read_bytes()[:300])
        needle = "damaged"
    with pytest.raises(SolutionFileError) as e:
        reach.MarginSolution.load(path, query=ask)
    assert needle in str(e.value) and str(path) in str(e.value)


def test_contingency_run_of_a_plugin_factory_calling_sys_exit_is_one_line(capsys):
    import tests.helpers.bad_input_plugins  # noqa: F401

    rc, out, err = run_main(cli.main, ["run", "--planner", "bi-exit-factory", "--goal", "left", "--prior", "0.5",
                                       "--driver", "noisily-rational", "--seed", "0", "--duration", "0.4"], capsys)
    assert rc == 1 and out == ""
    assert err.strip() == "error: the episode failed: planner 'bi-exit-factory' raised SystemExit(4)", err


def test_a_planner_that_prints_leaves_stdout_to_the_json(capsys):
    """What a plug-in prints goes to stderr under --json: stdout parses as the one record."""
    import json

    import tests.helpers.bad_input_plugins  # noqa: F401

    rc, out, err = run_main(cli.main, ["run", "--planner", "bi-print", "--goal", "left", "--prior", "0.5",
                                       "--driver", "noisily-rational", "--seed", "0", "--duration", "0.4",
                                       "--json"], capsys)
    assert rc == 0, err
    assert json.loads(out)["config"]["planner"] == "bi-print"
    assert "planning at t = 0.0 s" in err


def test_a_planner_raising_keyboard_interrupt_itself_is_a_planner_failure_not_the_users(tmp_path, capsys):
    """Under the CLI's signal handlers a real SIGINT sets the flag first: a bare KeyboardInterrupt from a
    plug-in is its own failure, and the command finishes (it used to stop as if the user had pressed
    Ctrl-C, and a rerun met the same planner again)."""
    import tests.helpers.bad_input_plugins  # noqa: F401

    rc, out, err = run_main(cli.main, ["run", "--planner", "bi-kbd", "--goal", "left", "--prior", "0.5",
                                       "--driver", "noisily-rational", "--seed", "0", "--duration", "0.4",
                                       "--json"], capsys)
    assert rc != 130 and "interrupted" not in err, (rc, err)
    rec = json.loads(out)
    assert rec["planner_failures"] and "KeyboardInterrupt" in str(rec["planner_failures"][0]), rec["planner_failures"]


def test_a_write_error_without_a_file_name_is_reported_with_the_file(tmp_path, monkeypatch):
    """ulimit -f / a full disk raise OSError(EFBIG) with no file name: the message used to read
    "error: : File too large"."""
    import errno
    from pathlib import Path

    from contingency.report.outputs import atomic_write_text, os_error_line

    def too_large(self, *a, **k):
        raise OSError(errno.EFBIG, "File too large")

    target = tmp_path / "table.md"
    target.write_text("the good table\n")
    monkeypatch.setattr(Path, "write_text", too_large)
    with pytest.raises(OSError) as e:
        atomic_write_text(target, "new")
    monkeypatch.undo()
    assert os_error_line(e.value) == f"error: {target}: File too large"
    assert target.read_text() == "the good table\n" and sorted(p.name for p in tmp_path.iterdir()) == ["table.md"]
    assert os_error_line(OSError(errno.EMFILE, "Too many open files")) == \
        "error: Too many open files (while writing the outputs)"


def test_contingency_run_builds_a_plugin_factory_once(capsys):
    """check_planner builds a plug-in to see what its factory returns; the episode uses that very planner
    (a factory with side effects, e.g. opening a log or a device, ran twice)."""
    import tests.helpers.bad_input_plugins as plugins

    plugins.BUILT.clear()
    rc, out, err = run_main(cli.main, ["run", "--planner", "bi-count", "--goal", "left", "--prior", "0.5",
                                       "--driver", "noisily-rational", "--seed", "0", "--duration", "0.4"], capsys)
    assert rc == 0, err
    assert plugins.BUILT == [1]
