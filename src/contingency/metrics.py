"""Geometric episode metrics: car footprints and the signed distance between them.

Frame: highway-env's intersection frame (x right, y down, heading from +x towards +y), metres.
The signed distance of two convex polygons is their Euclidean distance when they are apart and minus
their penetration depth (the shortest translation that separates them) when they overlap; 0 = touching.
"""

from __future__ import annotations

import numpy as np

__all__ = ["footprint", "signed_distance", "polygon_signed_distance"]

CAR_LENGTH_M = 5.0
"""highway-env ``Vehicle.LENGTH`` (m)."""
CAR_WIDTH_M = 2.0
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
