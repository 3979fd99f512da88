"""Simulated human drivers: the model's own (:mod:`~contingency.drivers.model`), the humans the analysis
did not assume (:mod:`~contingency.drivers.off_model`) and the registry by name
(:mod:`~contingency.drivers.registry`)."""
