"""Plan-library cold plans (ContingencyConfig.rti_cold = "library"): every plan meets the full nonlinear
constraints (numpy check of test_rti), the lookup picks the nearest entry in the normalised feature
distance, the library and its plans are deterministic, and bad settings raise clear errors."""
from __future__ import annotations

import math

import numpy as np
import pytest

from contingency.human.prediction import RouteFollowingPredictor
from contingency.planners.base import PlannerInput
from contingency.planners.contingency import ContingencyConfig, ContingencyPlanner
from contingency.planners.contingency.library import LibraryEntry, PlanLibrary, build_plan_library
from tests.contingency.test_rti import _check_full_constraints

CFG = ContingencyConfig(solver="rti", rti_cold="library")
PRED = RouteFollowingPredictor(6.0)


def _inp(ry: float, rv: float, hy: float, b0: float) -> PlannerInput:
    return PlannerInput(0.0, np.array([2.0, ry, -math.pi / 2, rv]), np.array([[-2.0, hy, math.pi / 2]]),
                        np.array([b0, 1.0 - b0]))


# the grid (robot y, speed, human y, belief of "straight"; the robot starts at one place, as in the paper
# scene) and problems between its points
GRID = [(30.0, rv, hy, b0) for rv in (4.0, 8.0) for hy in (-20.0, -30.0) for b0 in (0.3, 0.7)]
QUERIES = [(30.0, 5.0, -23.0, 0.5), (30.0, 7.0, -27.0, 0.4), (30.0, 6.5, -28.0, 0.6), (30.0, 4.5, -21.0, 0.35)]


@pytest.fixture(scope="module")
def library():
    pl = ContingencyPlanner(predictor=PRED, config=CFG)
    return build_plan_library((pl, _inp(*g)) for g in GRID)


def test_library_cold_plans_meet_the_full_constraints(library):
    assert len(library) + library.failed == len(GRID) and len(library) >= len(GRID) - 2
    assert library.build_s > 0
    pl = ContingencyPlanner(predictor=PRED, config=CFG)
    pl.plan_library = library
    rti_plans = 0
    for q in QUERIES:
        pl.reset()
        inp = _inp(*q)
        out = pl.plan(inp)
        assert out.diagnostics.success, out.diagnostics.status
        st = out.diagnostics.status
        _check_full_constraints(CFG, inp, out, dict(pl.last_tree), 1e-9 if st == "rti" else 1e-6)
        rti_plans += st == "rti"
        assert st == "rti" or "ipopt: Solve_Succeeded" in st  # else Ipopt's cold plan
    assert pl.rti_solves == len(QUERIES) and pl.rti_fallbacks == len(QUERIES) - rti_plans
    assert rti_plans >= len(QUERIES) - 1


def _entry(features: list[float], hyps=("straight", "left")) -> LibraryEntry:
    z = np.zeros((2, 3))
    return LibraryEntry(hyps, np.array(features, float), (z,), (z,), z, (z,), 0.0)


def test_nearest_entry_uses_the_normalised_distance():
    # feature 0 spans 100, feature 1 spans 1: per spread, (50, 0.9) is nearer (0.5, 0.1) than (0, 0)...
    a, b, c = _entry([0.0, 0.0]), _entry([100.0, 1.0]), _entry([50.0, 0.9])
    lib = PlanLibrary(CFG.nlp_key(), [a, b, c])
    assert lib.nearest(("straight", "left"), np.array([40.0, 0.8])) is c
    # ... though in raw units (0, 0) is nearer
    assert lib.nearest(("straight", "left"), np.array([10.0, 0.0])) is a
    assert lib.nearest(("straight", "left"), np.array([95.0, 1.0])) is b
    # an exact tie goes to the first built; other hypotheses: no entry
    tie = PlanLibrary(CFG.nlp_key(), [_entry([0.0, 0.0]), _entry([2.0, 0.0])])
    assert tie.nearest(("straight", "left"), np.array([1.0, 0.0])) is tie.entries[0]
    assert lib.nearest(("left",), np.array([0.0, 0.0])) is None
    with pytest.raises(ValueError, match="features"):
        lib.nearest(("straight", "left"), np.array([0.0]))


def test_library_and_its_plans_are_deterministic(library):
    pl = ContingencyPlanner(predictor=PRED, config=CFG)
    again = build_plan_library((pl, _inp(*g)) for g in GRID[:3])
    for e, f in zip(library.entries[:3], again.entries):
        assert e.hyps == f.hyps and e.cost == f.cost
        for x, y in zip((e.features, e.U0, *e.Ds, *e.Xs, *e.Us), (f.features, f.U0, *f.Ds, *f.Xs, *f.Us)):
            assert np.array_equal(x, y)
    outs = []
    for _ in range(2):
        pl = ContingencyPlanner(predictor=PRED, config=CFG)
        pl.plan_library = library
        o = pl.plan(_inp(*QUERIES[0]))
        outs.append((o.acceleration, o.steering, o.diagnostics.status, o.diagnostics.iterations,
                     {h: (X.tobytes(), U.tobytes()) for h, (X, U) in pl.last_tree.items()}))
    assert outs[0] == outs[1]


@pytest.mark.parametrize("field,value", [("rti_cold", "libary"), ("rti_library_iterations", 0),
                                         ("rti_library_iterations", 2.0), ("rti_library_converge", 0.0),
                                         ("rti_library_candidates", 0), ("rti_library_candidates", 1.5)])
def test_library_settings_are_validated(field, value):
    with pytest.raises(ValueError, match=field):
        ContingencyConfig(**{field: value})


def test_library_errors_are_clear():
    assert ContingencyConfig().rti_cold == "ipopt"  # the default is unchanged
    pl = ContingencyPlanner(predictor=PRED, config=CFG)
    with pytest.raises(ValueError, match="plan_library"):
        pl.plan(_inp(*QUERIES[0]))
    with pytest.raises(ValueError, match="cases"):
        build_plan_library([])
    other = ContingencyPlanner(predictor=PRED, config=ContingencyConfig(solver="rti", rti_cold="library", margin=0.7))
    with pytest.raises(ValueError, match="same configuration"):
        build_plan_library([(pl, _inp(*GRID[0])), (other, _inp(*GRID[1]))])
    other.plan_library = PlanLibrary(CFG.nlp_key(), [_entry([0.0] * 9)])
    with pytest.raises(ValueError, match="plan_library was built for another configuration"):
        other.plan(_inp(*QUERIES[0]))
