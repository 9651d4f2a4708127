"""``--mesh-field anchored``: the distance field held to the start's own surface wherever
the flow moved it by less than half a pixel (fracrecon.redistance.anchor_planes)."""

import math

import numpy as np
import pytest

from fracrecon.errors import ParameterError
from fracrecon.pipeline import reconstruct
from fracrecon.presets import DEFAULTS, PRESETS
from fracrecon.redistance import (
    ANCHOR,
    DISTANCE_SCALE,
    MESH_FIELDS,
    anchor_planes,
    moved_across,
)
from fracrecon.solver import SolverParameters
from fracrecon.stack import SliceStack


def test_anchor_planes_keeps_the_start_but_where_the_flow_moved_far():
    field = np.full((1, 1, 5), 0.3, dtype=np.float32)
    start_distance = np.array([[[-2.0, -0.4, 0.2, 0.6, 3.0]]])
    flow = np.array([[[-1.0, 0.5, -0.5, -0.7, 1.0]]])
    moved = moved_across(flow, start_distance)
    np.testing.assert_array_equal(moved, [[[False, False, False, True, False]]])
    anchor_planes(field, start_distance, moved)
    kept = np.tanh(start_distance / DISTANCE_SCALE).astype(np.float32)
    # voxels 0 and 4: the flow agrees; 1 and 2: it crossed from 0.4 and 0.2 px (kept);
    # 3: it crossed from 0.6 px >= ANCHOR, so the flow's own field stays there
    assert ANCHOR == 0.5
    np.testing.assert_array_equal(field[0, 0, [0, 1, 2, 4]], kept[0, 0, [0, 1, 2, 4]])
    assert field[0, 0, 3] == np.float32(0.3)


def _stack():
    y, x = np.mgrid[:40, :40]
    radii = (6, 11, 13, 9, 5)  # a ball's sections, unevenly curved
    masks = np.stack([(y - 20) ** 2 + (x - 20 - 2 * k) ** 2 < r**2 for k, r in enumerate(radii)])
    return SliceStack(masks.astype(np.uint8), positions=np.arange(5) * 4.0)


def _params(**changes):
    values = dict(s=0.5, nh=4, interface=0.75, init="aligned", start_slices=4, flow_time=1.0)
    return SolverParameters(**{**values, **changes})


def test_the_anchored_field_is_the_start_where_the_flow_only_moved_a_little():
    stack = _stack()
    flow = reconstruct(stack, _params())
    start = reconstruct(stack, _params(max_iter=0))
    anchored = flow.mesh_volume("anchored")
    distance = flow.mesh_volume("distance")
    s = start.window_phase.astype(np.float64)
    scale = math.sqrt(2.0) * flow.params.eps / flow.params.cell
    d_start = scale * np.arctanh(np.clip(s, -1 + 1e-12, 1 - 1e-12))
    gaps = np.zeros(len(s), bool)
    for i in range(len(stack) - 1):
        gaps[i * 4 + 1 : (i + 1) * 4] = True
    moved = ((flow.window_phase > 0) != (s > 0)) & (np.abs(d_start) >= ANCHOR)
    inner = gaps[:, None, None] & ~moved
    # the starts are held as float16 distances: 2**-11 of a distance's size
    np.testing.assert_allclose(
        anchored[inner], np.tanh(d_start / DISTANCE_SCALE)[inner], rtol=0, atol=5e-4
    )
    np.testing.assert_array_equal(
        anchored[gaps[:, None, None] & moved], distance[gaps[:, None, None] & moved]
    )
    np.testing.assert_array_equal(anchored[~gaps], distance[~gaps])  # slice planes as they are
    # the flow did move voxels across the start's surface, all within half a pixel here
    assert ((flow.window_phase > 0) != (s > 0))[gaps].any()
    # a start kept as it is (no flow) is its own anchored field
    np.testing.assert_array_equal(start.mesh_volume("anchored"), start.mesh_volume("distance"))


def test_the_starts_the_solve_keeps_give_the_anchored_field_of_starts_made_again():
    # keep_starts: each gap's start comes back from the solve (here from worker
    # processes) as float16 distances, and the anchored field need not make it again
    stack = _stack()
    kept = reconstruct(stack, _params(), keep_starts=True, jobs=2)
    again = reconstruct(stack, _params())
    assert again.start_distances is None and len(kept.start_distances) == len(stack) - 1
    start = reconstruct(stack, _params(max_iter=0)).window_phase.astype(np.float64)
    scale = math.sqrt(2.0) * kept.params.eps / kept.params.cell
    for i, distance in enumerate(kept.start_distances):
        y0, y1, x0, x1 = kept.gap_windows[i]
        assert distance.dtype == np.float16 and distance.shape == (3, y1 - y0, x1 - x0)
        gy0, _, gx0, _ = kept.window
        own = start[i * 4 + 1 : i * 4 + 4, y0 - gy0 : y1 - gy0, x0 - gx0 : x1 - gx0]
        near = np.abs(own) < 0.99  # within the profile, where the distance is resolved
        d_own = scale * np.arctanh(own[near])
        np.testing.assert_allclose(distance[near], d_own, rtol=2e-3, atol=1e-3)
    np.testing.assert_array_equal(kept.window_phase, again.window_phase)
    # the starts made again are the kept ones exactly (float16 both)
    np.testing.assert_array_equal(kept.mesh_volume("anchored"), again.mesh_volume("anchored"))


def test_the_linear_start_and_the_baselines_have_nothing_to_hold_to():
    stack = _stack()
    linear = reconstruct(stack, _params(init="linear"))
    np.testing.assert_array_equal(linear.mesh_volume("anchored"), linear.mesh_volume("distance"))
    sdf = reconstruct(stack, _params(), method="sdf")
    np.testing.assert_array_equal(sdf.mesh_volume("anchored"), sdf.mesh_volume("distance"))


def test_the_anchored_mesh_is_closed_and_an_option():
    rec = reconstruct(_stack(), _params())
    mesh = rec.to_mesh(field="anchored")
    assert mesh.is_watertight and mesh.volume > 0
    with pytest.raises(ParameterError, match="anchored field is meshed at level 0"):
        rec.to_mesh(field="anchored", level=0.5)
    assert "anchored" in MESH_FIELDS
    assert DEFAULTS["mesh_field"] == "anchored" and PRESETS["paper"]["mesh_field"] == "phase"


def test_the_default_label_map_is_the_inside_of_the_anchored_field(cli, tmp_path):
    # the label map is the inside of the field the mesh is made of, not of the phase:
    # where the flow moved a voxel centre across the start's surface from less than half
    # a pixel, the mesh (anchored) and the label map both keep the start's side
    import nibabel as nib

    from fracrecon.io import read_stack
    from fracrecon.pipeline import cubic_steps
    from fracrecon.presets import solver_values

    source = tmp_path / "ball.nii.gz"
    data = _stack().images.transpose(2, 1, 0)  # (x, y, z), 1 mm pixels, 4 mm slices
    nib.save(nib.Nifti1Image(data, np.diag([1.0, 1.0, 4.0, 1.0])), source)
    maps = {field: tmp_path / f"{field}.nii.gz" for field in ("anchored", "distance")}
    for field, path in maps.items():
        result = cli("run", source, "--jobs", "1", "-o", tmp_path / f"{field}.stl",
                     "--mesh-field", field, "--label-map", path)  # fmt: skip
        assert result.exit_code == 0, result.output
    stack = read_stack(source)
    assert DEFAULTS["mesh_field"] == "anchored"
    rec = reconstruct(stack, SolverParameters(**solver_values(DEFAULTS, nh=cubic_steps(stack))))
    y0, y1, x0, x1 = rec.window
    written = {f: read_stack(p).images[:, y0:y1, x0:x1] > 0 for f, p in maps.items()}
    np.testing.assert_array_equal(written["anchored"], rec.mesh_volume("anchored") > 0)
    np.testing.assert_array_equal(written["distance"], rec.window_phase > 0)
    assert (written["anchored"] != written["distance"]).any()  # the anchoring shows
