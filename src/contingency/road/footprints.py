"""Every collision shape and distance between two cars, in one place.

Frame: highway-env's intersection frame (x right, y down, heading from +x towards +y); metres, radians.
Cars are ``VEHICLE_LENGTH`` x ``VEHICLE_WIDTH`` rectangles (highway-env's ``Vehicle.LENGTH`` / ``WIDTH``).

- The **metric** (what an episode reports, :func:`signed_distance`): the exact signed distance between
  the two rectangles (:func:`footprint`), negative = penetration depth when they overlap.
- The **optimiser's models** (covering shapes, written with an injectable math namespace so that the
  planner applies the same code to CasADi symbols): :class:`DiscFootprint` (n discs along the car),
  :class:`CapsuleFootprint` (a capsule), and :func:`collision_clearance`, the numpy clearance of those
  models between pose arrays (>= 0 means the covering shapes, hence the cars, do not overlap).

``contingency.road.footprints`` and ``contingency.road.bicycle`` re-export these names (their old home).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from contingency.road.geometry import NUMPY_OPS

__all__ = [
    "VEHICLE_LENGTH", "VEHICLE_WIDTH", "CAR_LENGTH_M", "CAR_WIDTH_M", "footprint", "polygon_signed_distance",
    "signed_distance", "DiscFootprint", "CapsuleFootprint", "collision_clearance",
]

VEHICLE_LENGTH = 5.0  # [m] Vehicle.LENGTH
VEHICLE_WIDTH = 2.0  # [m] Vehicle.WIDTH

# ------------------------------------------------------------------------ the metric: exact rectangles
CAR_LENGTH_M = VEHICLE_LENGTH
"""highway-env ``Vehicle.LENGTH`` (m)."""
CAR_WIDTH_M = VEHICLE_WIDTH
"""highway-env ``Vehicle.WIDTH`` (m)."""


def footprint(
    x: float, y: float, heading: float, length: float = CAR_LENGTH_M, width: float = CAR_WIDTH_M
) -> np.ndarray:
    """Corners (4, 2) of a car rectangle centred at (x, y) [m] with ``heading`` [rad], counter-ordered.

    Same corners and order as highway-env's ``RoadObject.polygon()`` without its repeated first corner.
    """
    if not (length > 0 and width > 0):
        raise ValueError(f"length and width must be > 0 m, got length={length}, width={width}")
    local = np.array(
        [
            [-length / 2, -width / 2],
            [-length / 2, +width / 2],
            [+length / 2, +width / 2],
            [+length / 2, -width / 2],
        ]
    )
    c, s = np.cos(heading), np.sin(heading)
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([x, y], dtype=float)


def _as_polygon(p: np.ndarray, name: str) -> np.ndarray:
    poly = np.asarray(p, dtype=float)
    if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 3:
        raise ValueError(f"{name} must be an (n >= 3, 2) array of corners, got shape {poly.shape}")
    if not np.all(np.isfinite(poly)):
        raise ValueError(f"{name} must contain finite coordinates")
    if poly.shape[0] > 3 and np.allclose(poly[0], poly[-1]):
        poly = poly[:-1]  # highway-env closes its polygons by repeating the first corner
    return poly


def _edge_normals(poly: np.ndarray) -> np.ndarray:
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
    norms = np.linalg.norm(normals, axis=1)
    return normals[norms > 0] / norms[norms > 0, None]


def _points_to_segments(points: np.ndarray, poly: np.ndarray) -> float:
    """Smallest distance from any of ``points`` (m, 2) to any edge of ``poly`` (n, 2)."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    ab = b - a  # (n, 2)
    ap = points[:, None, :] - a[None, :, :]  # (m, n, 2)
    denom = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
    t = np.clip(np.sum(ap * ab[None], axis=2) / denom[None], 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return float(np.min(np.linalg.norm(points[:, None, :] - closest, axis=2)))


def polygon_signed_distance(poly_a: np.ndarray, poly_b: np.ndarray) -> float:
    """Signed distance (m) between two convex polygons given as (n, 2) corner arrays.

    Apart: the exact Euclidean distance (attained between a corner of one and an edge of the other).
    Overlapping: minus the penetration depth, which for 2-D convex polygons is the smallest overlap of
    the projections onto the edge normals (separating-axis theorem).
    """
    a = _as_polygon(poly_a, "poly_a")
    b = _as_polygon(poly_b, "poly_b")
    axes = np.concatenate([_edge_normals(a), _edge_normals(b)])
    pa = a @ axes.T  # (na, n_axes)
    pb = b @ axes.T
    gap = np.maximum(pb.min(axis=0) - pa.max(axis=0), pa.min(axis=0) - pb.max(axis=0))
    if np.max(gap) > 0.0:
        return min(_points_to_segments(a, b), _points_to_segments(b, a))
    return float(np.max(gap))


def signed_distance(pose_a: np.ndarray, pose_b: np.ndarray) -> float:
    """Signed distance (m) between two highway-env car footprints at poses (x, y, heading)."""
    pa = np.asarray(pose_a, dtype=float)
    pb = np.asarray(pose_b, dtype=float)
    for name, p in (("pose_a", pa), ("pose_b", pb)):
        if p.shape != (3,):
            raise ValueError(f"{name} must be (x, y, heading), got shape {p.shape}")
    return polygon_signed_distance(footprint(*pa), footprint(*pb))


# ------------------------------------------------------------ the optimiser's covering shapes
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
