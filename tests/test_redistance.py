"""The distance field meshes are made from (fracrecon.redistance), against exact distances."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fracrecon.errors import ParameterError
from fracrecon.mesh import phase_to_mesh
from fracrecon.redistance import BAND, DISTANCE_SCALE, distance_field, plane_distance
from fracrecon.stack import SliceStack


def _profile(distance: np.ndarray, width: float) -> np.ndarray:
    """The tanh interface profile going from -0.9 to 0.9 over ``width`` pixels."""
    return np.tanh(2.0 * math.atanh(0.9) * distance / width)


@pytest.mark.parametrize("width", [0.75, 3.0, 11.0])
@pytest.mark.parametrize("angle", [0.0, 30.0])
def test_a_straight_contour_at_a_sub_pixel_place_is_found_exactly(width, angle):
    y, x = np.mgrid[:32, :40].astype(float)
    normal = np.array([math.cos(math.radians(angle)), math.sin(math.radians(angle))])
    truth = 17.3 - (x * normal[0] + y * normal[1])  # inside where positive
    phase = _profile(truth, width)
    got = plane_distance(phase)
    band = np.abs(phase) < BAND
    assert band.sum() > 20
    np.testing.assert_allclose(got[band], truth[band], atol=1e-6)
    assert np.array_equal(got > 0, phase > 0)


def test_a_disk_is_found_to_a_hundredth_of_a_pixel_and_far_away_has_the_right_sign():
    y, x = np.mgrid[:48, :48].astype(float)
    truth = 12.4 - np.hypot(y - 23.6, x - 24.2)
    phase = _profile(truth, 1.5)
    got = plane_distance(phase)
    band = np.abs(phase) < BAND
    assert np.abs(got[band] - truth[band]).max() < 0.01
    # away from the contour: the Euclidean distance of the inside, within a pixel
    assert np.abs(got[~band] - truth[~band]).max() < 1.0
    assert np.array_equal(got > 0, truth > 0)


def test_a_plane_without_a_contour_has_no_distance_and_keeps_its_phase():
    assert plane_distance(np.full((5, 5), -0.7)) is None
    assert plane_distance(np.full((5, 5), 0.9)) is None
    phase = np.full((3, 6, 6), -0.4, dtype=np.float32)
    phase[1, 2:4, 2:4] = 0.8
    field = distance_field(phase)
    assert field.dtype == np.float32 and field.shape == phase.shape
    np.testing.assert_array_equal(field[0], phase[0])
    np.testing.assert_array_equal(field[1] > 0, phase[1] > 0)
    assert field.base is not None and np.all(field.base[0] == -1.0)  # the -1 border
    with pytest.raises(ParameterError, match="distance_field"):
        distance_field(phase[0])


def test_the_field_keeps_every_plane_inside_and_maps_the_distance_through_the_scale():
    rng = np.random.default_rng(3)
    y, x = np.mgrid[:30, :30].astype(float)
    planes = [
        np.tanh(0.8 * (9.0 + rng.uniform(-2, 2) - np.hypot(y - 15, x - 14))) for _ in range(4)
    ]
    phase = np.array(planes, dtype=np.float32)
    field = distance_field(phase)
    assert np.array_equal(field > 0, phase > 0)
    d = plane_distance(phase[2])
    np.testing.assert_allclose(field[2], np.tanh(d / DISTANCE_SCALE), rtol=1e-6, atol=1e-7)


def _sphere_rms(volume: np.ndarray, centre: np.ndarray, radius: float) -> float:
    stack = SliceStack(np.zeros((2, *volume.shape[1:]), np.uint8), np.array([0.0, 1.0]))
    mesh = phase_to_mesh(volume, np.arange(volume.shape[0], dtype=float), stack)
    r = np.linalg.norm(mesh.vertices - centre, axis=1)
    return float(np.sqrt(np.mean((r - radius) ** 2)))


def test_a_sharp_sphere_meshed_as_a_distance_lies_on_the_sphere():
    """A sphere whose planes hold a sharp (0.75-pixel) interface, as the flow leaves
    them: meshed from the phase its vertices follow the pixel edges (0.083 px RMS);
    meshed from the distance field they lie on the sphere (0.046 px)."""
    z, y, x = np.mgrid[:28, :28, :28].astype(float)
    centre, radius = np.array([13.7, 14.2, 13.4]), 9.3  # (x, y, z) of the mesh
    truth = radius - np.sqrt((x - centre[0]) ** 2 + (y - centre[1]) ** 2 + (z - centre[2]) ** 2)
    phase = _profile(truth, 0.75).astype(np.float32)
    from_phase = _sphere_rms(phase, centre, radius)
    from_distance = _sphere_rms(distance_field(phase), centre, radius)
    assert from_distance < 0.06  # pixels
    assert from_distance < 0.6 * from_phase


def test_the_mesh_field_is_checked_before_any_work(cli, sample_pair, tmp_path):
    from fracrecon.job import Job

    pair = sample_pair("oblique")
    bad = cli("run", *pair, "--mesh-field", "level", "-o", tmp_path / "a.stl")
    assert bad.exit_code == 2 and "--mesh-field" in bad.output
    assert not (tmp_path / "a.stl").exists()
    stack = SliceStack(np.zeros((2, 4, 4), np.uint8), np.array([0.0, 1.0]))
    with pytest.raises(ParameterError, match="mesh_field must be one of distance, anchored, phase"):
        Job(stack, mesh_field="level")


def test_a_run_meshes_the_field_it_is_asked_for(cli, sample_pair, tmp_path):
    """--mesh-field phase is the phase's own mesh; the default differs from it, with the
    same inside (one body, a volume within 1%)."""
    import json

    import trimesh

    pair = sample_pair("oblique")
    meshes, volumes = {}, {}
    for field in ("phase", "distance"):
        out = tmp_path / f"{field}.stl"
        result = cli("run", *pair, "--mesh-field", field, "-o", out, "--json", "-", "-q")
        assert result.exit_code == 0, result.output
        record = json.loads(result.stdout)["results"][0]
        assert record["mesh_field"] == field
        meshes[field] = trimesh.load(out)
        volumes[field] = record["mesh"]["volume"]
        assert record["mesh"]["bodies"] == 1 and record["mesh"]["watertight"]
    assert not np.allclose(meshes["phase"].vertices[:50], meshes["distance"].vertices[:50])
    assert volumes["distance"] == pytest.approx(volumes["phase"], rel=0.01)


def test_a_reconstruction_replaces_only_the_planes_the_flow_filled():
    """Slice planes and a gap that kept its start (--ends start) hold the slice profile
    already and are meshed as they are; the planes the flow solved are replaced."""
    from fracrecon.pipeline import reconstruct
    from fracrecon.solver import SolverParameters

    y, x = np.mgrid[:32, :32]
    disk = ((y - 16) ** 2 + (x - 15) ** 2 < 49).astype(np.uint8)
    wide = ((y - 15) ** 2 + (x - 16) ** 2 < 81).astype(np.uint8)
    masks = SliceStack(np.stack([disk, wide, np.zeros_like(disk)]), np.array([0.0, 4.0, 8.0]))
    params = SolverParameters(
        nh=4, interface=0.75, s=0.5, init="aligned", slice_profile="sdf", ends="start"
    )
    rec = reconstruct(masks, params, crop_margin=None)
    assert rec.gaps[0].iterations > 0 and rec.gaps[1].stopped_by == "start"
    filled = rec._filled_planes()
    np.testing.assert_array_equal(
        filled, [False, True, True, True, False, False, False, False, False]
    )
    field = distance_field(rec.window_phase, filled)
    kept = ~filled
    np.testing.assert_array_equal(field[kept], rec.window_phase[kept])
    assert not np.allclose(field[1:4], rec.window_phase[1:4])
    assert np.array_equal(field > 0, rec.window_phase > 0)
    with pytest.raises(ParameterError, match="one bool per plane"):
        distance_field(rec.window_phase, filled[:-1])
