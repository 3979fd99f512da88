"""Results from stored episodes: the driving table (:mod:`~contingency.report.table`), its plot
(:mod:`~contingency.report.plots`) and output helpers (:mod:`~contingency.report.outputs`)."""
