"""Small joint systems shared by the reach tests."""
import numpy as np

import reach

LOG2 = np.log(2.0)
# Two likelihood tables whose log-ratios are exactly -log2, 0, +log2 (grid-aligned in log-odds).
P_INFORMATIVE = (np.array([0.5, 0.25, 0.25]), np.array([0.25, 0.25, 0.5]))
P_UNINFORMATIVE = (np.full(3, 1 / 3), np.full(3, 1 / 3))


def chain_system(n_x=9, dt=0.5):
    """1D chain x in {0..n_x-1}: controls move -1, 0, +1 node (clipped). Informative only at even x."""

    def dyn(x, u):
        return np.clip(x + (u - 1), 0, n_x - 1)

    def lik(x):
        even = (np.round(x[:, 0]).astype(int) % 2) == 0
        p = np.empty((x.shape[0], 3, 2))
        p[:, :, 0] = np.where(even[:, None], P_INFORMATIVE[0], P_UNINFORMATIVE[0])
        p[:, :, 1] = np.where(even[:, None], P_INFORMATIVE[1], P_UNINFORMATIVE[1])
        return p

    learner = reach.BayesLearner(lik, 2, "logodds")
    system = reach.JointSystem(dyn, learner, 3, 1, likelihood=lik, dt=dt, name="chain")
    grid = reach.Grid.from_axes([reach.Axis(0, n_x - 1, n_x, name="x")],
                                [reach.Axis(-8 * LOG2, 8 * LOG2, 17, name="logodds")])
    return system, grid


def point_goal_system(speed=0.5, beta=2.0, dt=1.0):
    """Planar point moving at fixed speed in 5 headings, Boltzmann on -distance to two goals."""
    goals = np.array([[2.0, 2.0], [2.0, -2.0]])
    headings = np.array([0.0, np.pi / 4, -np.pi / 4, np.pi / 2, -np.pi / 2])
    step = speed * dt * np.stack([np.cos(headings), np.sin(headings)], axis=1)

    def dyn(x, u):
        return x + step[u]

    def lik(x):
        nxt = x[:, None, :] + step[None, :, :]
        q = -np.linalg.norm(nxt[:, :, None, :] - goals[None, None, :, :], axis=3)  # (N, U, G)
        p = np.exp(beta * (q - q.max(axis=1, keepdims=True)))
        return p / p.sum(axis=1, keepdims=True)

    learner = reach.BayesLearner(lik, 2, "logodds")
    system = reach.JointSystem(dyn, learner, 5, 2, likelihood=lik, dt=dt, name="point")
    return system


def point_grid(n=41, n_e=81):
    return reach.Grid.from_axes([reach.Axis(-3, 5, n, name="x"), reach.Axis(-4, 4, n, name="y")],
                                [reach.Axis(-6, 6, n_e, name="logodds")])


class _TranslationBoxModel:
    """Interval extension of :func:`random_softmax_system` (independent of the system's own code paths
    except the Q interpolation it bounds)."""

    def __init__(self, steps, axes, q_at, beta):
        self.steps, self.axes, self.q_at, self.beta = steps, axes, q_at, beta
        self.periods = (None, None)
        self.resolution = tuple(a.spacing for a in axes)

    def step_box(self, lo, hi, u):
        return lo + self.steps[u], hi + self.steps[u]

    def log_likelihood_box(self, lo, hi):
        from reach.abstraction import softmax_log_likelihood_box

        return softmax_log_likelihood_box(self.q_at, self.axes, lo, hi, self.beta)


def random_softmax_system(seed: int, n_hyp: int = 2, n_u: int = 3, beta: float = 1.5, dt: float = 0.5):
    """Planar point with ``n_u`` random translations per step and a Boltzmann likelihood whose Q is a
    random table bilinearly interpolated on a 6 x 6 grid over [-2, 2]^2 (clamped outside), ``n_hyp``
    hypotheses, a log-odds Bayes learner and a box model (for ``reach.ttl_bounds``)."""
    rng = np.random.default_rng(seed)
    axes = (reach.Axis(-2.0, 2.0, 6, name="x"), reach.Axis(-2.0, 2.0, 6, name="y"))
    table = rng.normal(0.0, 1.0, (6, 6, n_u, n_hyp))
    ang = rng.uniform(0, 2 * np.pi, n_u)
    steps = 0.45 * np.stack([np.cos(ang), np.sin(ang)], axis=1)

    def q_at(x):
        x = np.atleast_2d(x)
        (i0, i1, wx, _), (j0, j1, wy, _) = axes[0].stencil(x[:, 0]), axes[1].stencil(x[:, 1])
        wx, wy = wx[:, None, None], wy[:, None, None]
        return ((1 - wx) * (1 - wy) * table[i0, j0] + wx * (1 - wy) * table[i1, j0]
                + (1 - wx) * wy * table[i0, j1] + wx * wy * table[i1, j1])

    def lik(x):
        z = beta * q_at(x)
        z = z - z.max(axis=1, keepdims=True)
        p = np.exp(z)
        return p / p.sum(axis=1, keepdims=True)

    def dyn(x, u):
        return x + steps[u]

    learner = reach.BayesLearner(lik, n_hyp, "logodds")
    return reach.JointSystem(dyn, learner, n_u, 2, likelihood=lik, dt=dt, name=f"random{seed}",
                             box_model=_TranslationBoxModel(steps, axes, q_at, beta))
