"""A small stand-in for reach's intersection model (same interface), shared by the contingency tests."""
import numpy as np

TURN, DT, SPEED = 2.0, 0.1, 6.0


class StandInModel:
    """reach-interface stand-in (Dubins step, Boltzmann likelihood, reach's own BayesLearner)."""

    dt = DT
    speed = SPEED
    turn_rates = np.array([-TURN, 0.0, TURN])
    goal_names = ("straight", "left")
    human_start = (-2.0, -20.0, np.pi / 2)  # 8 m before the stand-in's fork (y = -12 m)

    def __init__(self):
        from reach.learners import BayesLearner

        self.learner = BayesLearner(self.likelihood, n_hypotheses=2)

    def step(self, x, u):
        x = np.atleast_2d(np.asarray(x, float))
        u = np.broadcast_to(np.asarray(u), (x.shape[0],))
        w = self.turn_rates[u.astype(int)]
        return np.stack([x[:, 0] + SPEED * DT * np.cos(x[:, 2]), x[:, 1] + SPEED * DT * np.sin(x[:, 2]),
                         x[:, 2] + w * DT], axis=1)

    def likelihood(self, x):
        x = np.atleast_2d(x)
        q_s = np.broadcast_to(-np.abs(self.turn_rates)[None, :], (x.shape[0], 3))
        want_left = (x[:, 1] > -12)[:, None]  # the left-turner starts turning once past y = -12 m
        q_l = np.where(want_left, -np.abs(self.turn_rates + TURN)[None, :], q_s)
        p = np.exp(np.stack([q_s, q_l], axis=2))
        return p / p.sum(axis=1, keepdims=True)
