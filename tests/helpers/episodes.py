"""Episode functions for sweep tests (no simulator): workers import them by ``"module:function"``."""
import json
import os
import random
import sys
import time


def fake_episode(params: dict) -> dict:
    """Deterministic in the parameters; 'boom' raises, 'crash' kills the worker process."""
    time.sleep(float(params.get("delay_s", 0.0)))
    if params["planner"] == "boom":
        raise RuntimeError("planner boom raised on purpose")
    if params["planner"] == "crash":
        os._exit(3)
    rng = random.Random(json.dumps(params, sort_keys=True))
    return {
        "collision": rng.random() < 0.25,
        "min_distance_m": rng.gauss(0.8, 0.6),
        "goal_distance_m": rng.uniform(0.0, 8.0),
        "confidence_reached_s": None if rng.random() < 0.3 else rng.uniform(0.2, 2.0),
        "branch_time_s": rng.uniform(0.0, 1.5),
        "fallbacks": rng.randrange(3),
        "prior_seen": params["prior"],
    }


def imports_probe(params: dict) -> dict:
    """Reports whether the spec's plug-in module was imported in this (worker) process."""
    return {"imported": "tests.helpers.plugin" in sys.modules, **fake_episode(params)}
