import os
import tempfile
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
# Tests never write the user's cache (~/.cache/reach, nor a $REACH_CACHE_DIR the user set): they share one
# under the system's temporary folder (kept between runs so that TTL analyses are reused), or the folder
# $REACH_TEST_CACHE_DIR names (CI reuses it for its installed-package check).
os.environ["REACH_CACHE_DIR"] = os.environ.get("REACH_TEST_CACHE_DIR") or str(
    Path(tempfile.gettempdir()) / f"reach-test-cache-{os.getuid()}")

import gc
import sys

import pytest

# Process-wide caches of the package (human models with their Q tables, TTL oracles, worst-case trees,
# paper-scene planners) are released after each test module, so that the suite's memory does not grow
# with every module that builds its own models (the caches are per process by design).
_PROCESS_CACHES = {
    "contingency.human.model": ("_MODELS",),
    "contingency.episode.setup": ("_ORACLES", "_TRUE_GOAL_TTL"),
    "contingency.paper.prediction": ("_MODELS",),
    "contingency.paper.protocol": ("_PLANNERS",),
    "contingency.paper.spline_search": ("_TABLES",),
    "contingency.drivers.worst_case": ("_TREES",),
    "contingency.human.occupancy": ("_COVERS",),
}


@pytest.fixture(autouse=True, scope="module")
def _release_process_caches():
    yield
    for module, names in _PROCESS_CACHES.items():
        mod = sys.modules.get(module)
        for name in names if mod is not None else ():
            getattr(mod, name).clear()
    gc.collect()
