"""Module boundaries: branch policies without an import cycle, the sub-package layout, the sweep executors."""
def test_branching_imports_no_planner_module():
    """The branch policies take a structural input, so the planners import them, never the reverse."""
    import ast
    from pathlib import Path

    import contingency.planners.branching as branching

    tree = ast.parse(Path(branching.__file__).read_text())
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert imported and not {m for m in imported if m.startswith("contingency")}, sorted(imported)


def test_planner_input_satisfies_the_branch_input_protocol():
    import numpy as np

    from contingency.planners.branching import AdaptiveTTL, MaxTTLAtStart
    from contingency.planners.base import PlannerInput

    class Oracle:
        def branch_time_s(self, x_h, b):
            return float(x_h[0] + 10 * b[0])

    inp = PlannerInput(1.0, np.array([0.0, 0.0, 0.0, 5.0]), np.array([[1.0, 2.0, 0.5]]), np.array([0.2, 0.8]))
    assert AdaptiveTTL(Oracle()).branch_time_s(inp) == 3.0
    assert MaxTTLAtStart(Oracle()).branch_time_s(inp) == 3.0


def test_sweep_specs_ship_as_package_data_and_experiments_links_them():
    from pathlib import Path

    from contingency.configs import config_path, shipped_configs
    from contingency.sweep import default_config_path, load_spec

    root = Path(__file__).resolve().parents[2]
    assert {"driving_table", "driving_table_quick"} <= set(shipped_configs())
    for quick in (False, True):
        path = default_config_path(quick)
        assert path.parent.name == "configs" and path.parent.parent.name == "contingency"
        link = root / "experiments" / path.name
        assert link.is_symlink() and link.resolve() == path.resolve()
        assert load_spec(path).name == path.stem
    assert config_path("driving_table.toml") == default_config_path(False)
    import pytest

    with pytest.raises(ValueError, match="no sweep spec 'nope'"):
        config_path("nope")


OLD_MODULES = ("geometry", "footprints", "metrics", "robot", "human_model", "belief", "prediction", "world",
               "human_vehicle", "animation", "drivers_extra", "branching", "scenes", "paper_episode",
               "paper_table", "paper_values", "planners.spline_search", "store", "table", "env", "outputs")


def test_old_module_paths_are_gone():
    """One import path per name: the flat modules of the old layout no longer exist."""
    import importlib

    import pytest

    for name in OLD_MODULES:
        with pytest.raises(ModuleNotFoundError):
            importlib.import_module(f"contingency.{name}")


def test_car_footprint_constants_agree():
    from contingency.road import footprints

    assert footprints.CAR_LENGTH_M == footprints.VEHICLE_LENGTH == 5.0
    assert footprints.CAR_WIDTH_M == footprints.VEHICLE_WIDTH == 2.0


def test_sweep_package_rooms_and_the_old_names():
    import importlib

    import contingency.sweep as sweep
    from contingency.sweep import cli, run, runners, spec

    expand = importlib.import_module("contingency.sweep.expand")  # the attribute is the function expand()
    assert sweep.SweepSpec is spec.SweepSpec and sweep.expand is expand.expand
    assert sweep.run_sweep is run.run_sweep and sweep.main is cli.main
    assert sweep.execute_episode is runners.execute_episode
    # the default episode function's identity (part of every stored episode's hash) is unchanged
    assert sweep.DEFAULT_EPISODE_FN == "contingency.sweep:run_real_episode"
    assert runners._import_fn(sweep.DEFAULT_EPISODE_FN) is runners.run_real_episode
    for name in sweep.__all__:
        assert hasattr(sweep, name), name


def test_every_executor_runs_todo_and_records_each_result():
    from contingency.sweep.store import STATUS_OK
    from contingency.sweep import Episode, InlineExecutor, PoolExecutor, make_executor

    todo = [Episode({"i": i}, {"planner": "p", "goal": "straight", "prior": 0.5, "seed": i}, f"h{i}") for i in range(4)]
    for executor in (InlineExecutor(_double_seed), PoolExecutor("test_layout:_double_seed", workers=2),
                     make_executor(_double_seed, workers=0)):
        got = {}
        executor.run(todo, lambda ep, res: got.__setitem__(ep.config_hash, res))
        assert sorted(got) == [e.config_hash for e in todo]
        assert all(r[0] == STATUS_OK and r[1] == {"twice": 2 * int(h[1:])} for h, r in got.items())
    assert type(make_executor(_double_seed, workers=2)).__name__ == "PoolExecutor"
    assert type(make_executor(_double_seed, scheduler="tcp://x:1")).__name__ == "DaskExecutor"


def _double_seed(params):
    return {"twice": 2 * params["seed"]}


def test_human_model_protocol_is_the_one_boundary():
    """reach's intersection model and the tests' stand-in both satisfy contingency.human.model.HumanModel;
    start_pose / in_goal read either; load_human_model is one per-process cache."""
    import numpy as np
    from standins import StandInModel

    from contingency.human.model import HumanModel, in_goal, load_human_model, start_pose

    reach_model = load_human_model(None, preset="highway")
    assert load_human_model(None, preset="highway") is reach_model
    for m in (reach_model, StandInModel()):
        assert isinstance(m, HumanModel)
    assert start_pose(reach_model) == tuple(reach_model.config.start)
    assert start_pose(StandInModel()) == StandInModel.human_start
    assert in_goal(reach_model, np.array([-2.0, 14.0, np.pi / 2]), 0)  # inside the straight goal's region
    assert not in_goal(reach_model, np.array([-2.0, -25.0, np.pi / 2]), 0)
    assert not in_goal(StandInModel(), np.zeros(3), 0)  # no goal regions: never "reached"
