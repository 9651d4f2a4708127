"""Mesh against the true surface: area-weighted distances and the area error, checked on
meshes whose distances are known by construction."""

import math

import numpy as np
import pytest
import trimesh

from fracrecon.errors import ParameterError
from fracrecon.metrics import SurfaceError, surface_error, weighted_percentile
from fracrecon.phantoms import REFERENCE_TOLERANCE, make_phantom

RADIUS = 0.3 * 48 * 0.9  # the default sphere phantom's radius, mm


def _faceting(mesh: trimesh.Trimesh, radius: float) -> float:
    """How far inside a sphere of ``radius`` an inscribed mesh can be: ``R - h`` with
    ``h = sqrt(R^2 - rho^2)`` the distance of a face's plane from the centre, ``rho``
    the face's circumradius (its vertices are on the sphere)."""
    tri = mesh.triangles
    a, b, c = (np.linalg.norm(tri[:, i] - tri[:, (i + 1) % 3], axis=1) for i in range(3))
    rho = a * b * c / (4 * mesh.area_faces)
    return float(np.max(radius - np.sqrt(radius**2 - rho**2)))


@pytest.mark.parametrize("delta", [0.25, -0.4])
def test_a_sphere_of_radius_r_plus_delta_is_delta_from_the_sphere(delta):
    phantom = make_phantom("sphere")
    big = RADIUS + delta
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=big)
    mesh.apply_translation(phantom.centre)
    eps = _faceting(mesh, big)
    assert 0 < eps < 0.005  # the icosphere's own faceting, mm
    # every mesh point is at a radius in [R - eps, R], so its distance to the sphere of
    # radius r is in [delta - eps, delta] (delta > 0) or [|delta|, |delta| + eps]
    low, high = (delta - eps, delta) if delta > 0 else (-delta, -delta + eps)
    error = surface_error(mesh, phantom.truth_distance, true_area=phantom.true_area)
    for value in (error.rms, error.p95, error.mean, error.max):
        assert low - 1e-9 <= value <= high + 1e-9
    # the inscribed polyhedron holds the ball of radius R - eps and lies in that of R
    area_low = ((big - eps) ** 2 / RADIUS**2 - 1) * 100
    area_high = (big**2 / RADIUS**2 - 1) * 100
    assert area_low <= error.area_error <= area_high
    assert error.area == pytest.approx(mesh.area)
    assert error.samples > len(mesh.faces)
    # the same through the reference surface, to its stated tolerance (on fewer samples)
    exact = surface_error(mesh, phantom.truth_distance, sample_spacing=1.0)
    ref = surface_error(mesh, phantom.reference_distance, sample_spacing=1.0)
    assert ref.samples == exact.samples < error.samples
    for name in ("rms", "p95", "mean", "max"):
        assert getattr(ref, name) == pytest.approx(getattr(exact, name), abs=REFERENCE_TOLERANCE)


def _two_triangles(far_area: float) -> trimesh.Trimesh:
    """A right triangle of area 3 in the plane z = 1 and one of ``far_area`` at z = 2."""
    legs = 2 * far_area  # legs 1 and 2 far_area: area far_area
    vertices = [[0, 0, 1], [3, 0, 1], [0, 2, 1], [10, 0, 2], [11, 0, 2], [10, legs, 2]]
    return trimesh.Trimesh(vertices=vertices, faces=[[0, 1, 2], [3, 4, 5]], process=False)


def _to_the_plane(points):
    return np.abs(points[:, 2])  # distance to the plane z = 0


def _samples(mesh, spacing):
    from fracrecon.compare import surface_samples

    return surface_samples(mesh, spacing)


def test_two_triangles_give_the_hand_computed_area_weighted_statistics():
    mesh = _two_triangles(1.0)
    error = surface_error(mesh, _to_the_plane, true_area=5.0)
    # area 3 at distance 1 and area 1 at distance 2
    assert error.mean == pytest.approx((3 * 1 + 1 * 2) / 4)
    assert error.rms == pytest.approx(math.sqrt((3 * 1 + 1 * 4) / 4))
    assert error.p95 == 2.0  # only 75% of the area is within 1 mm
    assert error.max == 2.0
    assert error.area == pytest.approx(4.0)
    assert error.area_error == pytest.approx(-20.0)
    # the two triangles got unequal numbers of samples, not in the ratio of their areas:
    # an unweighted mean would be wrong
    points, owners = _samples(mesh, error.sample_spacing)
    counts = np.bincount(owners)
    assert counts[0] / counts[1] != pytest.approx(3.0, rel=0.05)
    assert _to_the_plane(points).mean() != pytest.approx(error.mean, rel=0.01)


def test_the_95th_percentile_is_the_near_distance_when_the_far_area_is_below_5_percent():
    error = surface_error(_two_triangles(0.1), _to_the_plane)  # 0.1 / 3.1 = 3.2% far
    assert error.p95 == 1.0 and error.max == 2.0
    assert error.mean == pytest.approx((3 + 0.2) / 3.1)
    assert error.rms == pytest.approx(math.sqrt((3 + 0.4) / 3.1))
    assert error.area_error is None
    d = error.to_dict()
    assert d["p95"] == 1.0 and d["area_error"] is None and set(d) >= {"rms", "samples"}
    assert isinstance(error, SurfaceError)


def test_weighted_percentile_by_hand():
    values = np.array([3.0, 1.0, 2.0, 4.0])
    weights = np.array([1.0, 1.0, 1.0, 1.0])
    # cumulative weight of 1, 2, 3, 4: 25%, 50%, 75%, 100%
    assert weighted_percentile(values, weights, 50) == 2.0
    assert weighted_percentile(values, weights, 50.1) == 3.0
    assert weighted_percentile(values, weights, 95) == 4.0
    assert weighted_percentile(values, weights, 0) == 1.0
    for q in (10, 33, 50, 66, 95, 100):
        assert weighted_percentile(values, weights, q) == np.percentile(
            values, q, method="inverted_cdf"
        )
    # one heavy value takes the percentiles it covers; a weightless one takes none
    assert weighted_percentile(values, [1, 1, 8, 0], 95) == 3.0
    assert weighted_percentile(values, [1, 1, 8, 0], 100) == 3.0
    assert weighted_percentile(values, [1, 0, 8, 1], 5) == 2.0  # 1.0 has no weight
    assert weighted_percentile(values, [1, 0, 8, 1], 0) == 2.0


def test_bad_inputs_are_refused_with_the_reason():
    mesh = _two_triangles(1.0)
    with pytest.raises(ParameterError, match="unsigned"):
        surface_error(mesh, lambda p: p[:, 2] - 1.5)
    with pytest.raises(ParameterError, match="unsigned"):
        surface_error(mesh, lambda p: np.full(len(p), np.nan))
    with pytest.raises(ParameterError, match="shape"):
        surface_error(mesh, lambda p: np.zeros((len(p), 1)))
    with pytest.raises(ParameterError, match="sample_spacing"):
        surface_error(mesh, _to_the_plane, sample_spacing=0.0)
    with pytest.raises(ParameterError, match="true_area"):
        surface_error(mesh, _to_the_plane, true_area=-1.0)
    empty = trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), int))
    with pytest.raises(ParameterError, match="no triangles"):
        surface_error(empty, _to_the_plane)
    with pytest.raises(ParameterError, match="weights"):
        weighted_percentile([1.0, 2.0], [0.0, 0.0], 50)
    with pytest.raises(ParameterError, match="percentile"):
        weighted_percentile([1.0, 2.0], [1.0, 1.0], 101)
