"""Helpers shared by the tests: exact-enumeration oracles (:mod:`~tests.helpers.oracle`), small systems
(:mod:`~tests.helpers.systems`), a stand-in human model (:mod:`~tests.helpers.standins`), test planners
(:mod:`~tests.helpers.planners`), fake episode functions for sweeps (:mod:`~tests.helpers.episodes`) and
the experiment-script loader (:mod:`~tests.helpers.experiments`)."""
