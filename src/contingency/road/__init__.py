"""The road and the robot car: intersection geometry and routes (:mod:`~contingency.road.geometry`), car
footprints, collision clearances and signed distances (:mod:`~contingency.road.footprints`), the kinematic
bicycle (:mod:`~contingency.road.bicycle`)."""
