"""The gymnasium env as docs/gym.md describes it: its id, 12 observations named in the docstring, no warning."""
import warnings

import numpy as np


def test_registered_id_makes_the_env_without_a_warning(tmp_path, monkeypatch):
    import gymnasium as gym

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make("contingency.gym_env:contingency/Intersection-v0", goal="left", prior=0.5)
        obs, info = env.reset(seed=0)
        obs2, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
    assert obs.shape == (12,) and obs.dtype == np.float32 and info["true_goal"] == "left"
    assert abs(obs[10] - 0.5) < 1e-6 and obs[11] == 0.0 and abs(obs2[11] - 0.1) < 1e-6  # belief, time (s)
    assert np.isfinite(reward) and not terminated and not truncated
    env.close()


def test_docstring_names_every_observation_and_the_reward():
    from contingency.gym_env import IntersectionEnv

    doc = IntersectionEnv.__doc__
    assert all(f"[{i}]" in doc for i in range(12)) and "Reward:" in doc and "x right, y down" in doc
