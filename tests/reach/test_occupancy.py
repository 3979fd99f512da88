"""reach.forward_occupancy against an independent enumeration: every state that some sequence of likely
controls reaches (each control with P(u | x; g) >= delta at the exact state, computed here from the human
model's own likelihood and Dubins step, not through reach.exact or reach.Query) lies inside the cover,
for the exact phase and for the box phase (forced early with a tiny max_nodes); a witness search that
steers towards the cover's extremes over the full 6 s horizon does not escape it."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from reach import forward_occupancy

DELTA = 0.27
STARTS = [(-2.0, -25.0, math.pi / 2), (-1.679, -22.653, 1.4444), (-3.5, -16.0, math.pi / 2 + 0.15),
          (-0.5, -20.0, math.pi / 2 - 0.15)]


@pytest.fixture(scope="module")
def model():
    from reach.scenarios.intersection import build_model

    return build_model("highway")


def _likely(model, x: np.ndarray, g: int) -> np.ndarray:
    """(N, n_u) mask of P(u | x; g) >= delta at the exact states, from the human model itself."""
    return model.human.likelihood(x)[:, :, g] >= DELTA


def _enumerate(model, x0, g: int, steps: int) -> list[np.ndarray]:
    """All states reached by every likely control sequence of each length (sequence by sequence)."""
    levels = [np.array([x0], dtype=float)]
    for _ in range(steps):
        x = levels[-1]
        ok = _likely(model, x, g)
        nxt = [model.human.step(x[ok[:, u]], u) for u in range(ok.shape[1]) if ok[:, u].any()]
        levels.append(np.concatenate(nxt))
    return levels


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("g", [0, 1])
@pytest.mark.parametrize("max_nodes", [1, 3, 100_000])
def test_every_enumerated_state_lies_in_the_cover(model, g, max_nodes, compiled):
    """8 steps exactly enumerated (up to 3^8 sequences) from four starts, on and off the lane centre; the
    compiled occupancy (the Dubins box model's) and the generic code."""
    for x0 in STARTS:
        levels = _enumerate(model, x0, g, 8)
        occ = forward_occupancy(model.system, model.query(g, "max", DELTA), np.array(x0), 8, max_nodes=max_nodes,
                                compiled=compiled)
        for k, pts in enumerate(levels):
            assert occ.contains(pts, k).all(), (x0, k, max_nodes)
        if max_nodes == 100_000:  # the exact phase IS the enumerated set
            assert occ.exact and occ.exact_steps == 8
            for k, pts in enumerate(levels):
                got = {tuple(r) for r in occ.boxes[k][:, 0].round(9)}
                assert got == {tuple(r) for r in pts.round(9)}
        elif max(len(np.unique(lv, axis=0)) for lv in levels) > max_nodes:  # the box phase ran
            assert not occ.exact and occ.exact_steps < 8


def _witness(model, occ, x0, g: int, steps: int, beam: int = 48) -> tuple[int, float]:
    """Beam search over likely sequences that keeps, per step, the states most extreme in each coordinate
    (both signs, and the heading's distance from its start) and checks them against the cover; returns
    (states checked, the largest lateral spread of the kept states)."""
    front, checked, spread = np.array([x0], dtype=float), 0, 0.0
    for k in range(1, steps + 1):
        ok = _likely(model, front, g)
        # what the simulated human does once in its goal region: keep the lane (zero turn rate)
        keep = int(np.argmin(np.abs(np.asarray(model.turn_rates))))
        ok[model.human.in_goal(front, g), keep] = True
        front = np.concatenate([model.human.step(front[ok[:, u]], u) for u in range(ok.shape[1]) if ok[:, u].any()])
        inside = occ.contains(front, k)
        assert inside.all(), (x0, k, front[~inside][:3])
        checked += front.shape[0]
        spread = max(spread, float(np.ptp(front[:, 0])))
        if front.shape[0] > beam:
            dpsi = np.abs((front[:, 2] - x0[2] + np.pi) % (2 * np.pi) - np.pi)
            keys = [front[:, 0], -front[:, 0], front[:, 1], -front[:, 1], dpsi, -dpsi]
            pick = np.unique(np.concatenate([np.argsort(-key, kind="stable")[: beam // len(keys)] for key in keys]))
            front = front[pick]
    return checked, spread


def _keep_lane_in_goal(model, g: int):
    """What the simulated human does once in goal ``g``'s region: keep the lane; as a generic callable
    ``extra`` and as the declarative rule the compiled occupancy takes."""
    from reach.occupancy import ControlInDisc

    goal = model.config.goals[g]
    keep = int(np.argmin(np.abs(np.asarray(model.turn_rates))))
    pad = 0.5 * math.hypot(model.human.axes[0].spacing, model.human.axes[1].spacing)

    def extra(lo, hi):  # keep-lane where a box may hold a state of the goal region (as the planner's covers)
        dx = np.maximum(np.maximum(lo[:, 0] - goal.x, goal.x - hi[:, 0]), 0.0)
        dy = np.maximum(np.maximum(lo[:, 1] - goal.y, goal.y - hi[:, 1]), 0.0)
        m = np.zeros((lo.shape[0], len(model.turn_rates)), dtype=bool)
        m[:, keep] = np.hypot(dx, dy) <= goal.radius + pad
        return m

    return extra, ControlInDisc(goal.x, goal.y, goal.radius + pad, keep, len(model.turn_rates))


@pytest.mark.slow
@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("g", [0, 1])
def test_a_witness_search_over_six_seconds_does_not_escape_the_cover(model, g, compiled):
    extra, disc = _keep_lane_in_goal(model, g)
    for x0 in STARTS:
        occ = forward_occupancy(model.system, model.query(g, "max", DELTA), np.array(x0), 60,
                                extra=disc if compiled else extra, compiled=compiled)
        checked, spread = _witness(model, occ, x0, g, 60)
        assert checked > 60
        if g == 0 and x0 == STARTS[0]:  # going straight on the lane centre one control is likely: exact
            assert occ.exact


def test_the_compiled_occupancy_applies_the_generic_rules_bit_for_bit(model, monkeypatch):
    """With the generic code's table rule (the bound over boxes of up to 512 vertex combinations, the
    Q grid's own cells beyond) the compiled occupancy returns the generic code's boxes bit for bit, over
    60 steps from the four starts (exact phase, box phase with merging and coarsening, the keep-lane disc)."""
    import reach.occupancy as ro

    monkeypatch.setattr(ro, "COMPILED_TABLE_VERTICES", ro.TABLE_VERTICES)
    monkeypatch.setattr(ro, "COMPILED_TABLE_SUB", 1)
    for g in (0, 1):
        extra, disc = _keep_lane_in_goal(model, g)
        q = model.query(g, "max", DELTA)
        assert disc(np.array([[0.0, 0.0, 0.0]]), np.array([[40.0, 40.0, 1.0]])).shape == (1, len(model.turn_rates))
        for x0 in STARTS:
            a = forward_occupancy(model.system, q, np.array(x0), 60, max_nodes=256, max_boxes=64, extra=extra,
                                  compiled=False)
            b = forward_occupancy(model.system, q, np.array(x0), 60, max_nodes=256, max_boxes=64, extra=disc)
            assert (a.exact_steps, a.exact) == (b.exact_steps, b.exact)
            assert a.exact_steps < 60 or g == 0
            for k, (x, y) in enumerate(zip(a.boxes, b.boxes)):
                assert x.shape == y.shape and np.array_equal(x, y), (g, x0, k)


def test_the_compiled_default_is_sound_and_at_most_a_quarter_looser(model):
    """The compiled default (a table of half cells; the bound itself only on boxes within one cell per
    axis): every enumerated state inside, and its boxes' x-y area at 3 s within 25 % of the generic
    code's (which bounds boxes of up to 512 vertex combinations: tighter, slower)."""
    extra, disc = _keep_lane_in_goal(model, 1)
    q = model.query(1, "max", DELTA)
    for x0 in STARTS[:2]:  # measured: area ratio 1.12 and 1.01 at 3 s
        a = forward_occupancy(model.system, q, np.array(x0), 30, max_nodes=1024, extra=extra, compiled=False)
        b = forward_occupancy(model.system, q, np.array(x0), 30, max_nodes=1024, extra=disc)
        assert not b.exact
        for k, pts in enumerate(_enumerate(model, x0, 1, 8)):
            assert b.contains(pts, k).all()
        assert 0 < a.area(30) <= b.area(30) <= 1.25 * a.area(30), (x0, a.area(30), b.area(30))


def test_the_cover_is_tight_where_it_is_exact_and_bounded_where_boxed(model):
    """Looseness: at 0.8 s from an off-centre start the boxed cover's x-y hull is within 0.5 m of the
    exact set's hull on every side (the exact phase, forced off at step 1, would give 0)."""
    x0 = STARTS[1]
    levels = _enumerate(model, x0, 0, 8)
    occ = forward_occupancy(model.system, model.query(0, "max", DELTA), np.array(x0), 8, max_nodes=1)
    b = occ.boxes[8]
    ex_lo, ex_hi = levels[8][:, :2].min(axis=0), levels[8][:, :2].max(axis=0)
    cv_lo, cv_hi = b[:, 0, :2].min(axis=0), b[:, 1, :2].max(axis=0)
    assert np.all(cv_lo <= ex_lo + 1e-9) and np.all(cv_hi >= ex_hi - 1e-9)
    assert np.all(ex_lo - cv_lo <= 0.5) and np.all(cv_hi - ex_hi <= 0.5), (ex_lo - cv_lo, cv_hi - ex_hi)
    assert occ.area(8) > 0.0


def test_bad_arguments_are_refused_by_name(model):
    q = model.query(0, "max", DELTA)
    x0 = np.array(STARTS[0])
    for kw, word in (({"steps": 0}, "steps"), ({"steps": math.inf}, "steps"), ({"steps": None}, "steps"),
                     ({"steps": 5, "max_nodes": 0}, "max_nodes"), ({"steps": 5, "max_nodes": math.nan}, "max_nodes"),
                     ({"steps": 5, "max_boxes": None}, "max_boxes"), ({"steps": 5, "time_budget_s": True}, "time_budget_s"),
                     ({"steps": 5, "time_budget_s": -1.0}, "time_budget_s")):
        steps = kw.pop("steps")
        with pytest.raises(ValueError, match=word):
            forward_occupancy(model.system, q, x0, steps, **kw)
    with pytest.raises(ValueError, match="z0"):
        forward_occupancy(model.system, q, np.array([1.0, 2.0]), 5)
    with pytest.raises(ValueError, match="NaN"):
        forward_occupancy(model.system, q, np.array([np.nan, 0.0, 0.0]), 5)


def test_the_cli_prints_the_cover_per_step(capsys):
    import json

    from reach.cli import main

    assert main(["occupancy", "intersection", "--state=-1.679,-22.653,1.4444", "--goal", "straight",
                 "--steps", "20", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    r = out["goals"]["straight"]
    assert len(r["per_step"]) == 21 and r["per_step"][0]["boxes"] == 1
    assert r["per_step"][20]["lo"][1] > -22.653 + 10.0  # 2 s at 6 m/s along the lane
    assert main(["occupancy", "intersection", "--goal", "nowhere"]) == 2
    assert "--goal" in capsys.readouterr().err
    assert main(["occupancy", "intersection", "--steps", "0"]) == 2
