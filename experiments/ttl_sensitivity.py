"""How discontinuous is the exact worst-case TTL? A resolution limit for every grid method.

For N states sampled where the human drives (``reach validate``'s regions), the exact TTL
(:func:`reach.exact_ttl_steps`) is computed at the state and at the four states moved by +-eps in x and
in y. A state is *near a jump* when one of those neighbours' exact TTLs differs from its own by 2 steps
or more. A grid answer interpolates node values: it cannot put a 2-step jump within eps of where the
exact one is unless its nodes are about eps apart, so the share of states near a jump at eps is a
lower bound on the share a grid of spacing >> eps gets wrong by 2+ steps *somewhere within eps* of
them. Prints one JSON object.

    python experiments/ttl_sensitivity.py [--preset highway] [--samples 100] [--eps 0.01 0.05 0.25] [--seed 0]
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
from tqdm import tqdm

from reach.exact import FrontierBudgetExceeded, exact_ttl_steps
from reach.scenarios.intersection import build_model, validation_samples


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="highway")
    ap.add_argument("--samples", type=int, default=100)
    ap.add_argument("--eps", type=float, nargs="+", default=[0.01, 0.05, 0.25], help="perturbations (m)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-nodes", type=int, default=300_000)
    args = ap.parse_args(argv)
    if args.samples < 1 or any(not (e > 0) for e in args.eps):
        raise SystemExit("error: --samples must be >= 1 and every --eps > 0")
    t0 = time.perf_counter()
    model = build_model(args.preset)
    z = validation_samples(model, args.preset, args.samples, args.seed)
    T = model.config.steps
    out = {"preset": args.preset, "samples": args.samples, "seed": args.seed, "by_goal": {}}
    for k, name in enumerate(model.goal_names):
        q = model.query(k, "max", 0.27, 0.9)

        def ttl(zz):
            try:
                s = int(exact_ttl_steps(model.system, q, zz, T, model.config.tol, max_nodes=args.max_nodes)[0])
            except FrontierBudgetExceeded:
                return None
            return T + 1 if s < 0 else s

        res = {}
        for eps in args.eps:
            near = n = 0
            for zi in tqdm(z, desc=f"{name} eps={eps}", leave=False):
                c = ttl(zi)
                if c is None:
                    continue
                nb = []
                for d in ((eps, 0), (-eps, 0), (0, eps), (0, -eps)):
                    zz = zi.copy()
                    zz[0] += d[0]
                    zz[1] += d[1]
                    nb.append(ttl(zz))
                nb = [v for v in nb if v is not None]
                n += 1
                near += any(abs(v - c) >= 2 for v in nb)
            res[f"{eps:g}"] = {"determined": n, "near_2step_jump": near / max(n, 1)}
        out["by_goal"][name] = res
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
