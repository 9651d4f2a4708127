"""The surface levers: slice profile, cubic cells, mesh smoothing, the paper preset."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from fracrecon.mesh import smooth_mesh
from fracrecon.pipeline import cubic_steps, reconstruct, resolve_steps
from fracrecon.solver import SolverParameters, slice_phase
from fracrecon.stack import SliceStack
from fracrecon.start import signed_distance


def _disk(n, centre, radius):
    y, x = np.mgrid[:n, :n]
    return (y - centre[0]) ** 2 + (x - centre[1]) ** 2 < radius**2


def test_the_sdf_slice_profile_is_the_interface_profile_of_the_distance():
    mask = _disk(40, (19.5, 20.5), 9)
    params = SolverParameters(slice_profile="sdf")
    phase = slice_phase(mask, params)
    expected = np.tanh(signed_distance(mask) * params.cell / (math.sqrt(2) * params.eps))
    np.testing.assert_allclose(phase, expected)
    assert np.array_equal(phase > 0, mask)  # the zero level is the slice's contour
    assert np.all(np.abs(phase) < 1) and phase.max() > 0.99  # saturates away from it
    hard = slice_phase(mask, SolverParameters())
    assert set(np.unique(hard)) == {-1.0, 1.0} and np.array_equal(hard > 0, mask)
    empty = np.zeros_like(mask)
    assert np.all(slice_phase(empty, params) == -1.0)
    assert np.all(slice_phase(~empty, params) == 1.0)


def test_a_reconstruction_with_sdf_slices_keeps_the_slice_masks():
    masks = np.stack([_disk(32, (15.5, 13.5), 7), _disk(32, (15.5, 18.5), 8)]).astype(np.uint8)
    stack = SliceStack(images=masks, positions=[0.0, 4.0])
    params = SolverParameters(nh=4, slice_profile="sdf", max_iter=300)
    rec = reconstruct(stack, params)
    full = rec.phase
    for k in (0, 1):
        plane = full[4 * k]
        assert np.array_equal(plane > 0, masks[k] > 0)
        assert len(np.unique(np.round(plane, 6))) > 3  # a profile, not +1/-1
    assert rec.converged


@pytest.mark.parametrize(
    ("spacing", "gap", "steps"),
    [((0.7, 0.7), 2.5, 4), ((1.0, 1.0), 4.0, 4), ((0.5, 0.8), 3.0, 6), ((1.0, 1.0), 1.0, 2)],
)
def test_cubic_steps_are_the_gap_over_the_pixel(spacing, gap, steps):
    stack = SliceStack(
        images=np.zeros((3, 8, 8), np.uint8), positions=[0.0, gap, 2 * gap], spacing=spacing
    )
    assert cubic_steps(stack) == steps
    params = resolve_steps(SolverParameters(), stack, auto=True)
    assert params.nh == steps and params.nz == SolverParameters(nh=steps).nz
    kept = resolve_steps(SolverParameters(nz=40), stack, auto=True, nz_given=True)
    assert (kept.nh, kept.nz) == (steps, 40)
    assert resolve_steps(SolverParameters(), stack, auto=False) == SolverParameters()


def test_taubin_smoothing_keeps_the_volume_and_removes_noise():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    rng = np.random.default_rng(1)
    noisy = sphere.copy()
    noisy.vertices += rng.normal(0, 0.3, noisy.vertices.shape)
    before = np.abs(np.linalg.norm(noisy.vertices, axis=1) - 10.0).mean()
    smooth_mesh(noisy, 10)
    after = np.abs(np.linalg.norm(noisy.vertices, axis=1) - 10.0).mean()
    assert after < before / 2
    assert noisy.volume == pytest.approx(sphere.volume, rel=0.02)
    with pytest.raises(Exception, match="iterations"):
        smooth_mesh(noisy, -1)


def _relaxed_width(s: float, eps: float) -> float:
    """-0.9..0.9 width (cells) of a relaxed flat interface (tools/calibrate_interface.py)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "tools" / "calibrate_interface.py"
    spec = importlib.util.spec_from_file_location("calibrate_interface", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.interface_cells(s, eps)


@pytest.mark.parametrize("s", [0.5, 0.75])
def test_an_interface_of_w_cells_is_as_wide_at_every_s(s):
    from fracrecon.solver import interface_eps, paper_eps

    assert interface_eps(4.0, 1.0) == pytest.approx(paper_eps())
    reference = _relaxed_width(1.0, interface_eps(3.0, 1.0))
    assert _relaxed_width(s, interface_eps(3.0, s)) == pytest.approx(reference, rel=0.06)
    # and the paper's eps at this s is far narrower: the staircase of issue 12
    assert _relaxed_width(s, paper_eps()) < reference / 2


def test_the_interface_decides_eps_for_every_s():
    import dataclasses

    from fracrecon.errors import ParameterError
    from fracrecon.solver import interface_eps

    params = SolverParameters(s=0.5, interface=3.0)
    assert params.eps == pytest.approx(interface_eps(3.0, 0.5))
    other = dataclasses.replace(params, s=1.0)
    assert other.eps == pytest.approx(interface_eps(3.0, 1.0))
    with pytest.raises(ParameterError, match="calibrated"):
        SolverParameters(s=0.1, interface=3.0)
    with pytest.raises(ParameterError, match="interface"):
        SolverParameters(interface=-1.0)


def test_ends_start_keeps_the_start_where_the_shape_ends_and_flows_elsewhere():
    from fracrecon.errors import ParameterError
    from fracrecon.solver import initial_phase, solve_gap

    disk = np.where(_disk(24, (12, 12), 6), 1.0, -1.0)
    empty = -np.ones((24, 24))
    params = SolverParameters(nh=4, init="aligned", interface=1.0, ends="start", max_iter=200)
    end = solve_gap(disk, empty, params)
    assert end.report.iterations == 0 and end.report.stopped_by == "start"
    np.testing.assert_array_equal(end.phase, initial_phase(disk, empty, 4, params))
    # between two non-empty slices the flow runs as before
    shifted = np.where(_disk(24, (12, 14), 6), 1.0, -1.0)
    assert solve_gap(disk, shifted, params).report.iterations > 0
    flow = solve_gap(disk, empty, SolverParameters(nh=4, ends="flow", max_iter=5))
    assert flow.report.iterations == 5
    with pytest.raises(ParameterError, match="ends"):
        SolverParameters(ends="cap")


def test_the_aligned_start_closes_an_ending_shape_two_thirds_of_the_way():
    from fracrecon.solver import initial_phase
    from fracrecon.start import START_END_DEPTH

    disk = _disk(40, (20, 20), 10)
    nh = 5  # no plane exactly where it closes
    phase = initial_phase(np.where(disk, 1.0, -1.0), -np.ones((40, 40)), nh,
                          SolverParameters(nh=nh, init="aligned", interface=1.0))  # fmt: skip
    inside = (phase > 0).reshape(nh + 1, -1).sum(axis=1)
    # d = (1 - t) d_disk - t depth max(d_disk) > 0 while t < 1 / (1 + depth)
    closes = 1.0 / (1.0 + START_END_DEPTH)
    for k in range(nh + 1):
        assert (inside[k] > 0) == (k / nh < closes), (k, inside)


def test_smoothing_is_trimesh_taubin_and_keeps_the_end_caps_on_the_slices():
    from trimesh.smoothing import filter_taubin

    from fracrecon.mesh import END_CAPS, phase_to_mesh

    disk = np.where(_disk(32, (16, 16), 9), 1.0, -1.0)
    stack = SliceStack(images=np.stack([disk > 0] * 3).astype(np.uint8), positions=[0, 4, 8])
    mesh = phase_to_mesh(np.stack([disk] * 9), np.arange(9.0), stack)
    caps = mesh.metadata[END_CAPS]
    assert caps.any() and not caps.all()
    z = mesh.vertices[:, 2]
    assert np.all((z[caps] < 0) | (z[caps] > 8)) and np.all((z[~caps] >= 0) & (z[~caps] <= 8))
    free = mesh.copy()
    free.metadata.pop(END_CAPS)
    expected = filter_taubin(mesh.copy(), lamb=0.5, nu=0.52, iterations=40)
    np.testing.assert_array_equal(smooth_mesh(free, 40).vertices, expected.vertices)
    held = smooth_mesh(mesh.copy(), 40)
    np.testing.assert_array_equal(held.vertices[caps], mesh.vertices[caps])
    assert np.ptp(held.vertices[:, 2]) == pytest.approx(np.ptp(mesh.vertices[:, 2]), abs=1e-9)
    assert np.ptp(expected.vertices[:, 2]) > np.ptp(mesh.vertices[:, 2]) + 0.05  # free: moved
