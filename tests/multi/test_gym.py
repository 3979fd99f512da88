"""The gymnasium env with several humans: gymnasium's checker, the documented observation, the episodes' step."""
from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from contingency.gym_env import IntersectionEnv


@pytest.mark.parametrize("scene, size, goal", [("two-oncoming", 20, "straight,left"),
                                               ("oncoming-crossing", 21, "straight,left"),
                                               ("platoon-crossing", 28, "straight,left,right")])
def test_several_humans_pass_the_checker_and_observe_what_the_docs_say(scene, size, goal):
    n = goal.count(",") + 1
    env = IntersectionEnv(n_humans=n, scene=scene, driver="noisily-rational,worst-case" + ",rational" * (n - 2),
                          goal=goal)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs.shape == (size,) and info["true_goals"] == goal.split(",")
    w = env.unwrapped._multi.world
    assert np.allclose(obs[:5], [*w.robot_state[:2], np.cos(w.robot_state[2]), np.sin(w.robot_state[2]),
                                 w.robot_state[3]], atol=1e-4)
    k = len(info["goal_names"][0])
    assert np.allclose(obs[5:7], w.human_states[0][:2], atol=1e-4) and obs[10:10 + k].sum() == pytest.approx(1, abs=1e-5)
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(np.array([0.2, 0.0], dtype=np.float32))
    assert len(info["min_distance_m"]) == n and not terminated and obs[-1] == pytest.approx(0.5)


def test_bad_several_human_arguments_are_refused():
    with pytest.raises(ValueError, match="needs a scene of that many humans"):
        IntersectionEnv(n_humans=4)
    with pytest.raises(ValueError, match="model, oracle and world_config are for one human"):
        IntersectionEnv(n_humans=2, world_config=object())
    with pytest.raises(ValueError, match="render_mode must be one of"):
        IntersectionEnv(n_humans=2, render_mode="human")
    with pytest.raises(ValueError, match="goal of human 1 must be one of"):
        IntersectionEnv(n_humans=2, scene="oncoming-crossing", goal="left,up")


def test_a_several_human_env_renders_its_scene():
    env = IntersectionEnv(n_humans=2, scene="two-oncoming", render_mode="rgb_array")
    with pytest.raises(RuntimeError, match="reset"):
        env.render()
    env.reset(seed=3)
    first = env.render()
    for _ in range(5):
        env.step(np.array([0.5, 0.0], dtype=np.float32))
    later = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3 and first.shape == later.shape
    assert not np.array_equal(first, later)  # the cars moved
    assert IntersectionEnv(n_humans=2).render() is None  # no render_mode: nothing drawn
