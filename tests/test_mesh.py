"""Meshes against analytic volumes, areas and placements."""

import math

import numpy as np
import pytest
import trimesh

from fracrecon.errors import OutputError, SolverError
from fracrecon.mesh import phase_to_mesh, summarize, write_mesh
from fracrecon.stack import SliceStack


def _geometry(shape, spacing=(1.0, 1.0), origin=(0, 0, 0), axes=None, frame="RAS"):
    return SliceStack(
        images=np.zeros((2, *shape)),
        positions=[0.0, 1.0],
        spacing=spacing,
        origin=origin,
        axes=np.eye(3) if axes is None else axes,
        frame=frame,
    )


def _cylinder_phase(positions, shape, spacing, centre, radius, width=1.0):
    dy, dx = spacing
    y = (np.arange(shape[0]) * dy)[:, None]
    x = (np.arange(shape[1]) * dx)[None, :]
    rho = np.hypot(x - centre[0], y - centre[1])
    plane = np.tanh((radius - rho) / width)
    return np.broadcast_to(plane, (len(positions), *shape)).copy()


@pytest.mark.parametrize(
    "positions",
    [np.linspace(0.0, 30.0, 11), np.array([0.0, 2.0, 3.0, 7.5, 12.0, 20.0, 30.0])],
    ids=["even", "uneven"],
)
def test_straight_cylinder_volume_and_area(positions):
    spacing = (0.5, 0.5)
    radius = 8.0
    phase = _cylinder_phase(positions, (48, 48), spacing, (12.0, 12.0), radius)
    mesh = phase_to_mesh(phase, positions, _geometry((48, 48), spacing))
    summary = summarize(mesh)
    length = positions[-1] - positions[0]
    assert summary.watertight and summary.bodies == 1
    assert summary.volume == pytest.approx(math.pi * radius**2 * length, rel=0.03)
    lateral = 2 * math.pi * radius * length
    caps = 2 * math.pi * radius**2
    assert summary.area == pytest.approx(lateral + caps, rel=0.03)
    # the caps lie on the end slices
    assert summary.bounds[0][2] == pytest.approx(positions[0], abs=1e-2)
    assert summary.bounds[1][2] == pytest.approx(positions[-1], abs=1e-2)


def test_sphere_at_anisotropic_spacing():
    spacing, dz = (0.8, 0.6), 1.1
    radius = 9.0
    positions = np.arange(25) * dz
    y = (np.arange(40) * spacing[0])[None, :, None]
    x = (np.arange(40) * spacing[1])[None, None, :]
    z = positions[:, None, None]
    dist = np.sqrt((x - 15.0) ** 2 + (y - 16.0) ** 2 + (z - 13.0) ** 2)
    phase = np.tanh((radius - dist) / 1.0)
    summary = summarize(phase_to_mesh(phase, positions, _geometry((40, 40), spacing)))
    assert summary.watertight and summary.bodies == 1
    assert summary.volume == pytest.approx(4 / 3 * math.pi * radius**3, rel=0.02)
    assert summary.area == pytest.approx(4 * math.pi * radius**2, rel=0.03)


def test_mesh_is_placed_through_origin_spacing_and_axes():
    # a box of inside pixels; rotated axes (det -1 too) must map corners exactly
    angle = math.radians(30)
    rot = np.array(
        [[1, 0, 0], [0, math.cos(angle), -math.sin(angle)], [0, math.sin(angle), math.cos(angle)]]
    )
    flip = np.diag([1.0, -1.0, 1.0])
    for axes in (rot, rot @ flip):
        geometry = _geometry((10, 12), spacing=(0.7, 0.4), origin=(5.0, -3.0, 2.0), axes=axes)
        positions = np.array([0.0, 2.0, 4.0, 6.0])
        phase = -np.ones((4, 10, 12))
        phase[:, 3:7, 2:9] = 1.0  # rows 3..6, columns 2..8
        mesh = phase_to_mesh(phase, positions, geometry)
        assert mesh.is_watertight and mesh.volume > 0
        # in-plane contour halfway between inside and outside pixels: columns 1.5..8.5, rows
        # 2.5..6.5, a 7 x 4 pixel rectangle whose four corners marching cubes cuts by
        # right triangles of legs 0.5 (area 1/8 pixel each)
        expected_volume = (7 * 4 - 4 / 8) * (0.4 * 0.7) * 6.0
        assert mesh.volume == pytest.approx(expected_volume, rel=1e-3)
        local = np.linalg.solve(
            geometry.world_matrix()[:3, :3], (mesh.vertices - geometry.origin).T
        ).T
        np.testing.assert_allclose(local.min(axis=0), [1.5, 2.5, 0.0], atol=1e-2)
        np.testing.assert_allclose(local.max(axis=0), [8.5, 6.5, 6.0], atol=1e-2)


def test_two_bodies_are_counted():
    phase = -np.ones((3, 20, 20))
    phase[:, 3:8, 3:8] = 1
    phase[:, 12:17, 12:17] = 1
    summary = summarize(phase_to_mesh(phase, np.arange(3.0), _geometry((20, 20))))
    assert summary.bodies == 2 and summary.watertight


@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply"])
def test_written_mesh_reads_back_with_the_same_volume(tmp_path, suffix):
    positions = np.linspace(0.0, 10.0, 6)
    phase = _cylinder_phase(positions, (24, 24), (1.0, 1.0), (12.0, 12.0), 6.0)
    mesh = phase_to_mesh(phase, positions, _geometry((24, 24)))
    path = tmp_path / f"out{suffix}"
    write_mesh(mesh, path)
    back = trimesh.load(path, force="mesh")
    assert back.volume == pytest.approx(mesh.volume, rel=1e-5)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]
    if suffix == ".stl":
        assert not path.read_bytes().startswith(b"solid")  # binary STL


def test_bad_outputs_are_refused(tmp_path):
    mesh = trimesh.creation.box()
    with pytest.raises(OutputError, match=r"\.stl, \.obj, \.ply, \.vtk, \.vtp"):
        write_mesh(mesh, tmp_path / "out.off")
    with pytest.raises(OutputError, match="does not exist"):
        write_mesh(mesh, tmp_path / "missing" / "out.stl")
    with pytest.raises(SolverError, match="nothing to mesh"):
        phase_to_mesh(-np.ones((2, 4, 4)), np.arange(2.0), _geometry((4, 4)))


def test_chunked_volume_and_area_are_exact_on_a_box_and_follow_the_winding():
    from fracrecon.mesh import _area, signed_volume

    box = trimesh.creation.box(extents=(2.0, 3.0, 5.0))
    box.apply_translation([400.0, -300.0, 1200.0])  # far from the origin, as in LPS mm
    assert signed_volume(box.vertices, box.faces, chunk=5) == pytest.approx(30.0, rel=1e-12)
    assert _area(box.vertices, box.faces, chunk=5) == pytest.approx(62.0, rel=1e-12)
    flipped = box.faces[:, ::-1]
    assert signed_volume(box.vertices, flipped) == pytest.approx(-30.0, rel=1e-12)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=7.0)
    assert signed_volume(sphere.vertices, sphere.faces, chunk=97) == pytest.approx(
        sphere.volume, rel=1e-12
    )


def test_stl_writer_gives_trimesh_bytes_in_chunks(tmp_path):
    from fracrecon.mesh import _write_binary_stl

    mesh = trimesh.creation.icosphere(subdivisions=2, radius=11.0)
    mesh.apply_translation([-50.0, 20.0, 300.0])
    path = tmp_path / "a.stl"
    _write_binary_stl(mesh.vertices, mesh.faces, path, chunk=7)
    assert path.read_bytes() == trimesh.exchange.stl.export_stl(mesh)
    # a degenerate facet gets a zero normal, as in trimesh
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    _write_binary_stl(vertices, np.array([[0, 1, 2]]), path)
    facet = np.frombuffer(path.read_bytes()[84:], dtype=np.float32, count=12)
    assert np.all(facet[:3] == 0) and np.array_equal(facet[3:], vertices.ravel())


def test_edge_topology_matches_trimesh_on_closed_open_and_split_meshes():
    from fracrecon.mesh import edge_topology

    box = trimesh.creation.box()
    sphere = trimesh.creation.icosphere(subdivisions=2)
    sphere.apply_translation([5.0, 0, 0])
    two = trimesh.util.concatenate([box, sphere])
    opened = trimesh.Trimesh(box.vertices, box.faces[1:], process=False)
    # two boxes sharing one vertex only: one body (vertex connectivity, as in trimesh)
    corner = trimesh.creation.box()
    corner.apply_translation(box.bounds[1] - corner.bounds[0])  # its min corner on box's max
    touching = trimesh.Trimesh(
        np.vstack([box.vertices, corner.vertices]),
        np.vstack([box.faces, corner.faces + 8]),
        process=True,
    )
    for mesh, truth in [
        (box, (True, 1)),
        (two, (True, 2)),
        (opened, (False, 1)),
        (touching, (True, 1)),
    ]:
        assert edge_topology(mesh.faces, len(mesh.vertices)) == truth
        assert truth == (mesh.is_watertight, mesh.body_count)


def test_a_phase_inside_a_minus_one_border_is_meshed_without_a_copy_and_alike():
    from fracrecon.mesh import _padding_around

    positions = np.linspace(0.0, 12.0, 7)
    phase = _cylinder_phase(positions, (20, 24), (1.0, 1.0), (12.0, 10.0), 6.0).astype(np.float32)
    phase[0, 10, 12] = 0.0  # a vertex exactly on the level, on the end plane
    base = np.full((9, 22, 26), -1.0, dtype=np.float32)
    base[1:-1, 1:-1, 1:-1] = phase
    view = base[1:-1, 1:-1, 1:-1]
    assert _padding_around(view, -1.0) is base
    geometry = _geometry((20, 24))
    a = phase_to_mesh(view, positions, geometry, offset=(3, 4))
    b = phase_to_mesh(phase.copy(), positions, geometry, offset=(3, 4))
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    # not a usable border: a +1 on it, another pad value, another view: padded as a copy
    base[0, 5, 5] = 1.0
    assert _padding_around(view, -1.0) is None
    base[0, 5, 5] = -1.0
    assert _padding_around(view, -2.0) is None
    assert _padding_around(base[1:-1, 1:-1, 2:], -1.0) is None
    assert _padding_around(base[:-2, 1:-1, 1:-1], -1.0) is None
    c = phase_to_mesh(base[1:-1, 1:-1, :-2], positions, geometry)
    assert c.is_watertight
