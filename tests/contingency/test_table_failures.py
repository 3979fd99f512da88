"""The table shows planner failures and fallbacks per row: a planner that raises at every step must not
look like a clean 0 %-collision row."""
from contingency.sweep.store import StoredEpisode
from contingency.report.table import ROW_KEYS, aggregate, build_table, to_csv, to_markdown


def _ep(h, planner, failures, fallbacks, collision=False):
    rec = {"goal_distance_m": 5.0, "min_distance_m": 3.0, "collision": collision, "fallbacks": fallbacks,
           "planner_failures": [{"time_s": 0.2 * i, "error": "RuntimeError: solver failed"} for i in range(failures)]}
    key = {"planner": planner, "prior": "uniform", "goal": "left", "driver": "noisily-rational", "seed": int(h[-1])}
    return StoredEpisode(h, key, {}, "ok", rec, None, 0.1)


def test_planner_failures_and_fallbacks_per_row():
    eps = [_ep("a1", "max-ttl", 0, 0), _ep("a2", "max-ttl", 0, 1),
           _ep("b1", "broken", 40, 40), _ep("b2", "broken", 40, 40), _ep("b3", "broken", 0, 0)]
    rows = {r["planner"]: r for r in aggregate(eps)}
    assert rows["broken"]["collision_rate"] == 0.0  # what used to be all the table said
    assert rows["broken"]["planner_failures_total"] == 80
    assert rows["broken"]["episodes_with_planner_failures"] == 2
    assert rows["broken"]["fallbacks_total"] == 80
    assert rows["max-ttl"]["planner_failures_total"] == 0 and rows["max-ttl"]["fallbacks_total"] == 1
    md = to_markdown(build_table(eps, ("max-ttl", "broken")))
    broken_line = next(ln for ln in md.splitlines() if ln.startswith("| broken"))
    assert broken_line.rstrip().endswith("| 80 (2) | 80 |"), broken_line
    header = md.splitlines()[0]
    assert "planner failures (episodes)" in header and "fallbacks" in header
    csv_head = to_csv(build_table(eps)).splitlines()[0].split(",")
    assert csv_head == list(ROW_KEYS) and "planner_failures_total" in csv_head
