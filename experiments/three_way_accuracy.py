"""Three-way intent (preset ``highway-3way``): worst-case grid TTL against exact TTL, per goal.

Starts: the lane start (-2, -25) heading south with the CLI's four beliefs (full horizon, 40 steps;
exact by forward search, :func:`reach.exact.exact_ttl_steps`), and three lane-centre starts before the
junction (as ``tests/reach/test_intersection_3way.py``). Prints one JSON object: per goal and start
``grid`` and ``exact`` steps (``null``: the exact frontier outgrew ``--max-nodes``) and their difference.

    python experiments/three_way_accuracy.py                       # the preset (arrival scheme, 31 x 31 log-odds)
    python experiments/three_way_accuracy.py --solver compact-value --n-belief 21   # the first version
    python experiments/three_way_accuracy.py --goals right --max-nodes 20000000     # needs ~10 GB for right
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from reach.exact import exact_ttl_steps
from reach.scenarios.intersection import build_model

LANE_START = (-2.0, -25.0, np.pi / 2)
BELIEFS = ((0.6, 0.2, 0.2), (0.2, 0.6, 0.2), (0.2, 0.2, 0.6), (0.34, 0.33, 0.33))
NEAR = (((-2.0, -16.0, np.pi / 2), (0.34, 0.33, 0.33)), ((-2.0, -14.0, np.pi / 2), (0.6, 0.2, 0.2)),
        ((-2.0, -12.0, np.pi / 2), (0.2, 0.2, 0.6)))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--solver", default=None, choices=["compact", "compact-value"], help="5-D scheme (default: the preset's)")
    ap.add_argument("--n-belief", type=int, default=None, help="log-odds nodes per axis (default: the preset's)")
    ap.add_argument("--goals", default="straight,left,right", help="comma-separated goal names")
    ap.add_argument("--max-nodes", type=int, default=4_000_000, help="exact search frontier budget")
    ap.add_argument("--no-exact-far", action="store_true", help="skip the exact search from the lane start")
    ap.add_argument("--admissible", default=None, choices=["node", "state"],
                    help="where U^t is evaluated (default: the preset's, the exact state)")
    args = ap.parse_args(argv)
    kw = {k: v for k, v in (("solver", args.solver), ("n_belief", args.n_belief), ("controls_at", args.admissible))
          if v is not None}
    m = build_model("highway-3way", **kw)
    starts = [(LANE_START, b) for b in BELIEFS] + list(NEAR)
    z = np.array([m.joint_state(x, np.array(b)) for x, b in starts])
    out = {"grid_shape": list(m.grid.shape), "solver": m.config.solver, "steps": m.config.steps,
           "starts": [{"x": list(map(float, x)), "belief": list(b)} for x, b in starts], "goals": {}}
    for name in args.goals.split(","):
        g = m.goal_names.index(name)
        t0 = time.perf_counter()
        grid = m.solve(g).ttl_steps(z)
        t_grid = time.perf_counter() - t0
        exact = []
        for i, zi in enumerate(z):
            if args.no_exact_far and i < len(BELIEFS):
                exact.append(None)
                continue
            steps = m.config.steps if i < len(BELIEFS) else 16
            try:
                exact.append(int(exact_ttl_steps(m.system, m.query(g), zi[None], steps, max_nodes=args.max_nodes)[0]))
            except ValueError:
                exact.append(None)
        out["goals"][name] = {"grid": grid.tolist(), "exact": exact, "solve_s": t_grid,
                              "grid_minus_exact": [None if e is None else int(k) - e for k, e in zip(grid, exact)]}
        print(json.dumps({name: out["goals"][name]}), flush=True)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
