"""Signed distance between car footprints, checked against an independent Minkowski-difference oracle."""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from contingency.road.footprints import footprint, polygon_signed_distance, signed_distance


def _oracle(a: np.ndarray, b: np.ndarray) -> float:
    """Signed distance of the origin to the Minkowski difference A - B (convex hull of vertex differences)."""
    diff = (a[:, None, :] - b[None, :, :]).reshape(-1, 2)
    hull = diff[ConvexHull(diff).vertices]  # counter-clockwise
    p = np.zeros(2)
    s = hull
    e = np.roll(hull, -1, axis=0)
    se = e - s
    t = np.clip(np.sum((p - s) * se, axis=1) / np.sum(se * se, axis=1), 0, 1)
    d = np.min(np.linalg.norm(s + t[:, None] * se - p, axis=1))
    cross = se[:, 0] * (p - s)[:, 1] - se[:, 1] * (p - s)[:, 0]
    inside = np.all(cross >= 0)
    return -d if inside else d


def test_footprint_matches_highway_env_polygon():
    from highway_env.vehicle.kinematics import Vehicle

    v = Vehicle(None, [3.0, -1.0], heading=0.7)
    np.testing.assert_allclose(footprint(3.0, -1.0, 0.7), v.polygon()[:-1], atol=1e-12)


def test_axis_aligned_cases():
    # centres 6 m apart along x, cars 5 m long: gap 1 m
    assert signed_distance([0, 0, 0], [6, 0, 0]) == pytest.approx(1.0)
    # 4.5 m apart: overlap 0.5 m
    assert signed_distance([0, 0, 0], [4.5, 0, 0]) == pytest.approx(-0.5)
    # side by side 3 m apart laterally: gap 1 m
    assert signed_distance([0, 0, 0], [0, 3, 0]) == pytest.approx(1.0)
    # corner to corner diagonal gap (1, 1): sqrt(2)
    assert signed_distance([0, 0, 0], [6, 3, 0]) == pytest.approx(np.sqrt(2))
    # identical poses: the smallest separating translation is the width, 2 m
    assert signed_distance([0, 0, 0], [0, 0, 0]) == pytest.approx(-2.0)


def test_random_rectangles_against_oracle():
    rng = np.random.default_rng(0)
    n_pos = n_neg = 0
    for _ in range(400):
        pa = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
        pb = np.array([*rng.uniform(-8, 8, size=2), rng.uniform(-np.pi, np.pi)])
        got = signed_distance(pa, pb)
        want = _oracle(footprint(*pa), footprint(*pb))
        assert got == pytest.approx(want, abs=1e-9)
        n_pos += got > 0
        n_neg += got < 0
    assert n_pos > 50 and n_neg > 50  # both branches exercised


def test_closed_polygon_accepted_and_bad_input_rejected():
    a = footprint(0, 0, 0)
    closed = np.vstack([a, a[:1]])
    b = footprint(7, 0, 0)
    assert polygon_signed_distance(closed, b) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="poly_a"):
        polygon_signed_distance(np.zeros((2, 2)), b)
    with pytest.raises(ValueError, match="pose_b"):
        signed_distance([0, 0, 0], [1, 2])
    with pytest.raises(ValueError, match="finite"):
        polygon_signed_distance(a, np.full((4, 2), np.nan))
