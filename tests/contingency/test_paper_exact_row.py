"""The paper scene's max-ttl-exact rows: the exact worst-case TTL of the reference model as branch time."""
import numpy as np
import pytest

import contingency.paper.spline_search  # noqa: F401 - registers the paper scene's planners
from contingency.episode.config import EpisodeConfig
from contingency.episode.run import run_episode
from contingency.paper.prediction import paper_ttl_s
from contingency.paper.scene import PAPER
from contingency.planners.registry import make_planner

DT = (15.5 / 29) / 6.0  # the reference preset's step (s)


def test_exact_branch_time_is_one_step_longer_than_the_grid_at_priors_05_08():
    for prior, steps in ((0.2, 15), (0.5, 16), (0.8, 16)):
        assert paper_ttl_s(prior)["max"] == pytest.approx(15 * DT)  # the reference grid: 1.3362 s
        assert paper_ttl_s(prior, exact=True)["max"] == pytest.approx(steps * DT)  # 1.4253 s at 0.5 / 0.8
    assert paper_ttl_s(0.5, exact=True)["max"] == pytest.approx(1.4253, abs=1e-4)


@pytest.mark.parametrize("planner", ["max-ttl-exact", "spline-search:max-ttl-exact"])
def test_max_ttl_exact_episode_branches_at_the_snapped_exact_time(planner):
    rec = run_episode(EpisodeConfig(planner=planner, goal="left", prior=0.8, driver="path-follower", scene="paper",
                                    execution="commit", robot_speed=4.0, human_speed=4.0)).to_dict()
    assert rec["requested_branch_time_s"] == pytest.approx(16 * DT)
    k = int(np.argmin(np.abs(PAPER.times - 16 * DT)))  # waypoint 9 (1.469 s); the grid's 1.3362 s snaps to 8
    assert k == 9 and rec["branch_time_s"] == pytest.approx(PAPER.times[k], abs=1e-6)


def test_max_ttl_exact_is_a_paper_scene_name():
    with pytest.raises(ValueError, match="row of the paper scene"):
        make_planner("max-ttl-exact")
