"""Test planners."""
from contingency.planners.base import Planner, PlannerDiagnostics, PlannerOutput


class Creep(Planner):
    """Drives straight at constant speed; raises at the configured step times."""

    def __init__(self, fail_at=(), fallback_at=()):
        self.fail_at, self.fallback_at = set(fail_at), set(fallback_at)
        self.k = 0

    def name(self):
        return "test-creep"

    def reset(self):
        self.k = 0

    def compute_plan(self, inp):
        k, self.k = self.k, self.k + 1
        if k in self.fail_at:
            raise RuntimeError("solver exploded")
        fb = "shared-segment" if k in self.fallback_at else None
        return PlannerOutput(0.0, 0.0, None, PlannerDiagnostics(solve_ms=1.0, fallback=fb, branch_time_s=0.3))
