"""The simulated world on highway-env: the intersection world (:mod:`~contingency.sim.world`), the human's
highway-env car (:mod:`~contingency.sim.vehicle`) and rendering (:mod:`~contingency.sim.animation`)."""
