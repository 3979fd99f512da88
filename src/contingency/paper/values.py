"""Table I of Bajcsy et al., "Analyzing Human Models that Adapt Online" (ICRA 2021), as data.

Values are mean (std) over initial conditions and true goals, as transcribed in
``shared/reference-setups.md`` (use case A). Efficiency is the robot's final distance to its
goal (lower is better); safety is the minimum distance between the two cars (negative means
the footprints overlap, i.e. a collision). The paper has no ``adaptive-ttl`` row.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["PaperRow", "PAPER_TABLE_I", "PAPER_PLANNER_LABELS", "paper_row"]


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's Table I, keyed by our planner name and prior kind."""

    planner: str
    prior: str
    label: str
    efficiency_mean_m: float
    efficiency_std_m: float
    safety_mean_m: float
    safety_std_m: float


#: The paper's row labels, keyed by our planner names.
PAPER_PLANNER_LABELS: dict[str, str] = {
    "safeguard-all": "Safeguard both",
    "heuristic": "Heuristic (0.3265 s)",
    "max-ttl": "Max TTL",
}

PAPER_TABLE_I: tuple[PaperRow, ...] = (
    PaperRow("safeguard-all", "n/a", "Safeguard both", 6.88, 1.14, 0.73, 0.95),
    PaperRow("heuristic", "correct", "Heuristic (0.3265 s)", 5.13, 1.89, 0.19, 0.21),
    PaperRow("heuristic", "incorrect", "Heuristic (0.3265 s)", 5.13, 1.89, -1.55, 0.99),
    PaperRow("heuristic", "uniform", "Heuristic (0.3265 s)", 6.10, 0.79, -0.76, 1.19),
    PaperRow("max-ttl", "correct", "Max TTL", 2.33, 2.29, 0.58, 0.77),
    PaperRow("max-ttl", "incorrect", "Max TTL", 5.25, 2.88, 0.54, 0.88),
    PaperRow("max-ttl", "uniform", "Max TTL", 3.42, 3.13, 0.55, 0.77),
)

_BY_KEY = {(r.planner, r.prior): r for r in PAPER_TABLE_I}


def paper_row(planner: str, prior: str) -> PaperRow | None:
    """The paper's row for ``(planner, prior)``, or ``None`` when the paper has no such row."""
    return _BY_KEY.get((planner, prior))
