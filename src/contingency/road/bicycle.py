"""highway-env's kinematic bicycle (``highway_env/vehicle/kinematics.py::Vehicle.step``), copied.

State ``[x, y, heading, speed]`` (m, m, rad, m/s) in highway-env's frame (y down), control
``[acceleration, steering]`` (m/s^2, rad). One forward-Euler step of length ``dt``:

    beta    = atan(tan(delta) / 2)                 # slip angle at the centre of gravity
    p      += v [cos(psi + beta), sin(psi + beta)] dt
    psi    += v sin(beta) / (L / 2) dt
    v      += a dt

with L = 5 m. highway-env holds an action for ``simulation_frequency // policy_frequency`` frames of
``1 / simulation_frequency`` s; :func:`bicycle_step` with ``substeps`` frames reproduces that exactly
(the speed clip to +-40 m/s is never reached by the planner, which keeps 0 <= v <= 10).
The step is written with an injectable math namespace so that the optimiser applies the same code
to CasADi symbols.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from contingency.road.geometry import NUMPY_OPS
from contingency.road.footprints import VEHICLE_LENGTH


def bicycle_step(state: Any, control: Any, dt: float, substeps: int = 1,
                 length: float = VEHICLE_LENGTH, ops: Any = NUMPY_OPS) -> list[Any]:
    """State after holding ``control`` for ``dt`` seconds split into ``substeps`` Euler frames.

    ``state`` = (x, y, heading, speed), ``control`` = (acceleration, steering); elements may be floats,
    numpy arrays (broadcast) or CasADi symbols (pass ``ops`` with sqrt/atan2/cos/sin/tan... ).
    Returns the new state as a list ``[x, y, heading, speed]``.
    """
    x, y, psi, v = state[0], state[1], state[2], state[3]
    a, delta = control[0], control[1]
    h = dt / substeps
    tan = getattr(ops, "tan", np.tan)
    atan = getattr(ops, "atan", np.arctan)
    beta = atan(0.5 * tan(delta))
    sb = ops.sin(beta)
    for _ in range(substeps):
        x = x + v * ops.cos(psi + beta) * h
        y = y + v * ops.sin(psi + beta) * h
        psi = psi + v * sb / (length / 2.0) * h
        v = v + a * h
    return [x, y, psi, v]


def rollout(state: np.ndarray, controls: np.ndarray, dt: float, substeps: int = 1) -> np.ndarray:
    """(n+1, 4) states from ``state`` (4,) under ``controls`` (n, 2), each held ``dt`` seconds."""
    state = np.asarray(state, dtype=float)
    controls = np.asarray(controls, dtype=float).reshape(-1, 2)
    out = np.empty((len(controls) + 1, 4))
    out[0] = state
    for k, u in enumerate(controls):
        out[k + 1] = bicycle_step(out[k], u, dt, substeps)
    return out
