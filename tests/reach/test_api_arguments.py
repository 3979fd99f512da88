"""Python API arguments of inf, nan, None or a bool are refused by name; Solution.load names a missing file
and a FIFO instead of calling them damaged (or blocking)."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

import reach


def _system():
    lik = lambda x: np.repeat(np.array([[[0.7, 0.3], [0.3, 0.7]]]), x.shape[0], axis=0)  # noqa: E731
    learner = reach.BayesLearner(lik, 2, "logodds")
    return reach.JointSystem(lambda x, u: x + (u - 0.5), learner, 2, 1, likelihood=lik, dt=1.0)


@pytest.mark.parametrize("name,value", [("steps", math.inf), ("steps", math.nan), ("steps", None), ("steps", True),
                                        ("max_nodes", math.inf), ("max_nodes", None), ("tol", math.nan),
                                        ("tol", None), ("time_budget_s", True), ("time_budget_s", math.inf)])
def test_bad_numbers_are_refused_by_name(name, value):
    system = _system()
    q = reach.Query(reach.BeliefTarget(0, 0.9), strategy="max")
    z0 = np.array([0.0, 0.0])
    kw = {"steps": 3, "tol": 0.0, "max_nodes": 100, "time_budget_s": None}
    kw[name] = value
    with pytest.raises(ValueError, match=name):
        reach.ttl_bounds(system, q, z0, kw["steps"], kw["tol"], max_nodes=kw["max_nodes"],
                         time_budget_s=kw["time_budget_s"])


def test_solution_load_names_a_missing_file_and_a_fifo(tmp_path):
    from reach.solve import SolutionFileError

    with pytest.raises(SolutionFileError, match="does not exist"):
        reach.Solution.load(tmp_path / "none.npz")
    os.mkfifo(tmp_path / "pipe.npz")
    with pytest.raises(SolutionFileError, match="not a regular file"):
        reach.Solution.load(tmp_path / "pipe.npz")
