"""Table I in the paper's own scene and protocol: the scene (:mod:`~contingency.paper.scene`), the
reference's spline planner (:mod:`~contingency.paper.spline_search`), the episode protocol
(:mod:`~contingency.paper.protocol`), the table (:mod:`~contingency.paper.table`) and the published values
(:mod:`~contingency.paper.values`)."""
