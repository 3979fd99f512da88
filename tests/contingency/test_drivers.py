"""Simulated human drivers: sampling, argmax, oracle-driven adversary, registry by name."""

import numpy as np
import pytest

from contingency.drivers.model import Driver, DriverContext
from contingency.drivers.registry import available_drivers, make_driver, register_driver

P_STRAIGHT = np.array([0.2, 0.7, 0.1])
P_LEFT = np.array([0.6, 0.3, 0.1])


class FakeModel:
    """Interface stand-in: 3 actions, goals (straight, left), state-independent likelihood."""

    dt = 0.1
    speed = 6.0
    turn_rates = np.array([-2.0, 0.0, 2.0])
    goal_names = ("straight", "left")

    def likelihood(self, x):
        x = np.atleast_2d(x)
        return np.broadcast_to(np.stack([P_STRAIGHT, P_LEFT], axis=1), (x.shape[0], 3, 2)).copy()


class FakeOracle:
    def __init__(self):
        self.calls = []

    def best_action(self, goal, x_h, b, step):
        self.calls.append((goal, step))
        return None if step >= 5 else 2


X0 = np.array([-2.0, -20.0, np.pi / 2])
B0 = np.array([0.5, 0.5])


def test_builtin_names():
    assert {"noisily-rational", "rational", "adversarial"} <= set(available_drivers())


def test_noisily_rational_samples_likelihood_and_is_seeded():
    d = make_driver("noisily-rational", DriverContext(FakeModel(), "left", seed=3))
    seq = [d.act(X0, B0, k) for k in range(4000)]
    freq = np.bincount(seq, minlength=3) / len(seq)
    np.testing.assert_allclose(freq, P_LEFT, atol=0.03)
    d.reset()
    assert [d.act(X0, B0, k) for k in range(50)] == seq[:50]
    other = make_driver("noisily-rational", DriverContext(FakeModel(), "left", seed=4))
    assert [other.act(X0, B0, k) for k in range(50)] != seq[:50]


def test_rational_is_argmax_of_true_goal():
    assert make_driver("rational", DriverContext(FakeModel(), "straight")).act(X0, B0, 0) == 1
    assert make_driver("rational", DriverContext(FakeModel(), "left")).act(X0, B0, 0) == 0


def test_adversarial_reads_oracle_and_falls_back_rationally():
    oracle = FakeOracle()
    built = []

    def factory():
        built.append(1)
        return oracle

    d = make_driver("adversarial", DriverContext(FakeModel(), "straight", oracle=factory))
    acts = [d.act(X0, B0, k) for k in range(8)]
    # action 2 has P = 0.1 < 0.27 under "straight": illegal, so the most likely action (1) is taken
    assert acts == [1] * 8 and d.fallback_steps == 8
    oracle.threshold = 0.05  # the oracle's own threshold is not the episode's delta: still illegal
    d = make_driver("adversarial", DriverContext(FakeModel(), "straight", oracle=oracle))
    assert [d.act(X0, B0, k) for k in range(3)] == [1] * 3
    # delta comes from the context (the episode's threshold): now action 2 is inside U^t
    d = make_driver("adversarial", DriverContext(FakeModel(), "straight", oracle=oracle, threshold=0.05))
    acts = [d.act(X0, B0, k) for k in range(8)]
    assert acts == [2] * 5 + [1] * 3  # past the oracle's answers (None): the most likely action
    assert d.fallback_steps == 3 and len(built) == 1
    assert oracle.calls[0] == (0, 0)  # goal index, step
    with pytest.raises(ValueError, match="oracle"):
        make_driver("adversarial", DriverContext(FakeModel(), "left"))


def test_registry_custom_driver_and_errors():
    class AlwaysLeft(Driver):
        name = "always-left-test"

        def act(self, x_h, belief, step):
            return 2

    register_driver("always-left-test", AlwaysLeft)
    assert make_driver("always-left-test", DriverContext(FakeModel(), "straight")).act(X0, B0, 0) == 2
    with pytest.raises(ValueError, match="already registered"):
        register_driver("always-left-test", AlwaysLeft)
    with pytest.raises(ValueError, match="valid drivers: .*noisily-rational"):
        make_driver("nope", DriverContext(FakeModel(), "straight"))
    with pytest.raises(ValueError, match="goal must be one of"):
        DriverContext(FakeModel(), "right")
    with pytest.raises(ValueError, match="seed"):
        DriverContext(FakeModel(), "left", seed=-1)
