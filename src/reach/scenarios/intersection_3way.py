"""Three-way intent at highway-env's intersection: the oncoming car goes straight, left or right.

Preset ``highway-3way`` (registered in :data:`reach.scenarios.intersection.PRESETS`): the ``highway``
scene (highway-env ``intersection-v0`` frame: x right, y down, heading clockwise on screen) widened
to the west exit, with a third goal. The human comes from the north at (-2, -25) heading +pi/2:

* ``straight``: south exit (-2, 14), heading pi/2;
* ``left``: east exit (18, 2), heading 0 (heading decreases: turn rate ``-v / 13``, highway-env's
  left-turn lane of radius 13 m around the corner (11, -11));
* ``right``: west exit (-18, -2), heading pi (heading increases: turn rate ``+v / 9``, highway-env's
  right-turn lane of radius 9 m around the corner (-11, -11)).

Controls ``{-v/13, 0, +v/9}``: holding each traces exactly one of highway-env's three lanes from the
north approach (a symmetric ``{-w, 0, +w}`` cannot: with w = v/13 the right turn runs on a 13 m arc
that is not highway-env's lane, with w = v/9 the left turn would cut inside its lane). Three controls
(not five: +-v/9 and +-v/13) keep the solve at the two-goal preset's cost per node; the two extra
turns match no lane from this approach.

The joint grid is 5-D (x, y, heading, log(b_straight / b_right), log(b_left / b_right)):
41 x 45 x 72 x 31 x 31 (1 m, 5 deg, 0.4 in log-odds over [-6, 6]; 127.7 M states), solved by
:func:`reach.compact.solve_compact` with ``scheme="arrival"`` (``solver="compact"``): the recurrence
interpolates arrival times, which vary about linearly along trajectories, instead of the value,
whose level set the interpolation smears. Against exact search from the lane start (-2, -25) and
enumeration near the junction (README, "Three-way intent") all three goals are within one step;
the value scheme on the old 21 x 21 log-odds grid (``solver="compact-value", n_belief=21``) was up
to 3 steps late near the junction and 1-6 steps late from the lane start.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Sequence

import numpy as np

from ..compact import CompactSolution, solve_compact
from .dubins import Goal

LEFT_RADIUS_M = 13.0  # highway-env left-turn lane radius
RIGHT_RADIUS_M = 9.0  # highway-env right-turn lane radius
GOAL_NAMES = ("straight", "left", "right")
# IntersectionConfig.solver -> reach.compact.solve_compact(scheme=...): "compact" interpolates arrival
# times (default), "compact-value" the value function (the first version, with n_belief=21)
SCHEMES = {"compact": "arrival", "compact-value": "value"}


def three_way_turn_rates(speed: float) -> tuple[float, float, float]:
    """Turn rates (rad/s) ``(-v/13, 0, +v/9)``: left lane, straight, right lane at ``speed`` m/s."""
    return (-float(speed) / LEFT_RADIUS_M, 0.0, float(speed) / RIGHT_RADIUS_M)


def highway_3way():
    """The ``highway-3way`` preset (see module docstring)."""
    from .intersection import IntersectionConfig

    speed = 6.0
    return IntersectionConfig(
        frame="highway-env", x_range=(-20.0, 20.0), y_range=(-28.0, 16.0), n_xy=(41, 45), n_heading=72,
        speed=speed, dt=0.1, steps=40, turn_rate=speed / LEFT_RADIUS_M,
        goals=(Goal("straight", -2.0, 14.0, np.pi / 2, radius=2.0, heading_tol=np.pi / 6),
               Goal("left", 18.0, 2.0, 0.0, radius=2.0, heading_tol=np.pi / 6),
               Goal("right", -18.0, -2.0, np.pi, radius=2.0, heading_tol=np.pi / 6)),
        start=(-2.0, -25.0, np.pi / 2), road="fillets", block=7.0, half_road=4.0, stop_action=False,
        mode="linear", belief_coords="logodds", n_belief=31, belief_range=(-6.0, 6.0), belief_clip=None,
        target="threshold", tol=0.0, off_road_reward=-300.0, q_n_xy=(81, 89), q_n_heading=72,
        turn_rates=three_way_turn_rates(speed), solver="compact", controls_at="state")


def _source_hash() -> str:
    here = Path(__file__).resolve()
    h = hashlib.sha256()
    for f in (here, here.parent.parent / "compact.py", here.parent.parent / "logodds_kernels.py"):
        h.update(f.read_bytes())
    return h.hexdigest()[:12]


def compact_solve(model, goal: int, strategy: str = "max", threshold: float = 0.27, confidence: float = 0.9,
                  cache: bool = True, progress: bool = True) -> CompactSolution:
    """The 5-D backward solve of one goal (first-hit map), cached on disk by the full configuration."""
    from .intersection import cache_dir, publish

    c = model.config
    if c.mode != "linear" or c.belief_coords != "logodds" or len(c.goals) != 3 or c.target != "threshold":
        raise ValueError("solver='compact' needs 3 goals, mode='linear', belief_coords='logodds', target='threshold'")
    if c.solver not in SCHEMES:
        raise ValueError(f"solver must be one of {sorted(SCHEMES)} for the 5-D solve, got {c.solver!r}")
    q = model.query(goal, strategy, threshold, confidence)
    key = hashlib.sha256(json.dumps([c.key(), _source_hash(), goal, strategy, float(threshold), float(confidence)])
                         .encode()).hexdigest()[:20]
    path = cache_dir() / f"intersection-hit-{key}.npz"
    if cache and path.exists():
        try:
            return CompactSolution.load(path, system=model.system, query=q)
        except Exception:  # a corrupt cache entry is recomputed
            path.unlink(missing_ok=True)
    sol = solve_compact(model.system, model.grid, q, c.steps, tol=c.tol, progress=progress, scheme=SCHEMES[c.solver],
                        config={"intersection": c.to_dict(), "goal": goal, "threshold": threshold,
                                "confidence": confidence})
    if cache:
        publish(sol, path)
    return sol


def parse_belief(text: str, n_goals: int) -> list[float]:
    """``"0.6,0.2,0.2"`` -> a belief vector over ``n_goals`` goals: entries in (0, 1) summing to 1
    (within 1e-6; renormalised). ValueError naming ``--belief`` otherwise."""
    try:
        b = [float(v) for v in str(text).split(",")]
    except ValueError:
        raise ValueError(f"--belief must be {n_goals} comma-separated numbers, got {text!r}") from None
    if len(b) != n_goals:
        raise ValueError(f"--belief needs {n_goals} entries (one per goal), got {len(b)} in {text!r}")
    if not all(np.isfinite(v) and 0 < v < 1 for v in b):
        raise ValueError(f"--belief entries must lie in (0, 1), got {text!r}")
    s = sum(b)
    if abs(s - 1.0) > 1e-2:
        raise ValueError(f"--belief entries must sum to 1, got {s:.6g} in {text!r}")
    return [v / s for v in b]


def ttl_rows(model, sols: Sequence, beliefs: Sequence[Sequence[float]], x_h=None) -> list[dict]:
    """One result row per belief: ``{"belief", "ttl_s" (per goal name; None = not learned), "branch_time_s"}``."""
    import math

    x = model.config.start if x_h is None else x_h
    rows = []
    for b in beliefs:
        z = model.joint_state(x, np.asarray(b, dtype=float))[None]
        ttl = {name: float(s.ttl(z)[0]) for name, s in zip(model.goal_names, sols)}
        fin = lambda v: None if not math.isfinite(v) else round(float(v), 6)
        rows.append({"belief": [round(float(v), 6) for v in b], "ttl_s": {k: fin(v) for k, v in ttl.items()},
                     "branch_time_s": fin(max(ttl.values()))})
    return rows
