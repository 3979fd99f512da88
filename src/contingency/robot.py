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

from dataclasses import dataclass
from typing import Any

import numpy as np

from .geometry import NUMPY_OPS

VEHICLE_LENGTH = 5.0  # [m] Vehicle.LENGTH
VEHICLE_WIDTH = 2.0  # [m] Vehicle.WIDTH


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


@dataclass(frozen=True)
class DiscFootprint:
    """A length x width rectangle covered by ``n`` equal discs centred on its long axis.

    Disc centres sit at offsets ``(i + 1/2) L / n - L / 2`` along the heading; the radius
    ``sqrt((L / 2n)^2 + (W / 2)^2)`` covers each of the n equal sub-rectangles (and so the car).
    """

    length: float = VEHICLE_LENGTH
    width: float = VEHICLE_WIDTH
    n: int = 3

    def __post_init__(self) -> None:
        if not (self.length > 0 and self.width > 0):
            raise ValueError(f"length and width must be > 0, got {self.length}, {self.width}")
        if not (isinstance(self.n, (int, np.integer)) and 1 <= self.n <= 10):
            raise ValueError(f"n (discs per car) must be an integer in [1, 10], got {self.n!r}")

    @property
    def offsets(self) -> np.ndarray:
        return (np.arange(self.n) + 0.5) * self.length / self.n - self.length / 2

    @property
    def radius(self) -> float:
        return float(np.hypot(self.length / (2 * self.n), self.width / 2))

    def centres(self, x: Any, y: Any, heading: Any, ops: Any = NUMPY_OPS) -> list[tuple[Any, Any]]:
        """Disc centres (m) of a car at (x, y, heading); works on CasADi symbols with ``ops``."""
        c, s = ops.cos(heading), ops.sin(heading)
        return [(x + float(o) * c, y + float(o) * s) for o in self.offsets]


@dataclass(frozen=True)
class CapsuleFootprint:
    """A length x width rectangle covered by a capsule: the points within ``radius`` of the segment
    ``+-half_segment`` along the heading; radius = distance from a corner to the segment's end, so the
    capsule contains the rectangle (default half_segment 2 m: radius 1.118 m for a 5 x 2 m car)."""

    length: float = VEHICLE_LENGTH
    width: float = VEHICLE_WIDTH
    half_segment: float = 2.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.half_segment <= self.length / 2:
            raise ValueError(f"half_segment must be in [0, length/2], got {self.half_segment!r}")

    @property
    def radius(self) -> float:
        return float(np.hypot(self.length / 2 - self.half_segment, self.width / 2))

    def distance2(self, px: Any, py: Any, x: Any, y: Any, heading: Any, ops: Any = NUMPY_OPS) -> Any:
        """Squared distance (m^2) from points (px, py) to the capsule's segment (car at x, y, heading)."""
        ux, uy = ops.cos(heading), ops.sin(heading)
        dx, dy = px - x, py - y
        t = ops.fmax(-self.half_segment, ops.fmin(self.half_segment, dx * ux + dy * uy))
        ex, ey = dx - t * ux, dy - t * uy
        return ex * ex + ey * ey


def collision_clearance(robot: np.ndarray, human: np.ndarray, model: str = "capsule", discs: int = 3,
                        margin: float = 0.0) -> np.ndarray:
    """Per row, the clearance (m) of the optimiser's collision model between robot poses (n, >=3) and
    human poses (n, 3): the smallest distance between the primitives minus what they need, minus
    ``margin``; >= 0 means no overlap of the covering shapes (hence none of the cars).

    ``model``: "capsule" (robot discs vs the human's capsule) or "pairs"/"softmin" (disc vs disc).
    """
    robot, human = np.atleast_2d(robot), np.atleast_2d(human)
    fp = DiscFootprint(VEHICLE_LENGTH, VEHICLE_WIDTH, discs)
    rc = fp.centres(robot[:, 0], robot[:, 1], robot[:, 2])
    if model == "capsule":
        cap = CapsuleFootprint()
        d = np.min([np.sqrt(cap.distance2(cx, cy, human[:, 0], human[:, 1], human[:, 2])) for cx, cy in rc], axis=0)
        return d - (fp.radius + cap.radius + margin)
    if model in ("pairs", "softmin"):
        hc = fp.centres(human[:, 0], human[:, 1], human[:, 2])
        d = np.min([np.hypot(cx - qx, cy - qy) for cx, cy in rc for qx, qy in hc], axis=0)
        return d - (2 * fp.radius + margin)
    raise ValueError(f"model must be 'capsule', 'pairs' or 'softmin', got {model!r}")
