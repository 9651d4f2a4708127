"""Ground-truth phantoms: analytic volumes against voxel counts, their topology, and
their surfaces (level functions, exact and reference distances, areas)."""

import functools
import math

import numpy as np
import pytest
import trimesh
from scipy import ndimage
from scipy.spatial import cKDTree
from skimage.measure import euler_number

from fracrecon import phantoms
from fracrecon.errors import ParameterError
from fracrecon.mesh import phase_to_mesh
from fracrecon.metrics import surface_error
from fracrecon.phantoms import (
    PHANTOMS,
    REFERENCE_EDGE_TOLERANCE,
    REFERENCE_TOLERANCE,
    make_phantom,
    oblique_ellipsoid,
    touching_blobs,
)

FOV = 48 * 0.9  # field of view of the default phantoms, mm: the shapes scale with it


def _components(mask2d):
    return ndimage.label(mask2d)[1]


@pytest.mark.parametrize("name", sorted(PHANTOMS))
def test_voxel_volume_matches_the_analytic_volume(name):
    phantom = make_phantom(name)
    assert phantom.voxel_volume == pytest.approx(phantom.volume, rel=0.015)
    stack = phantom.stack
    assert stack.images.dtype == np.uint8 and set(np.unique(stack.images)) == {0, 1}
    # anisotropic: rows, columns and slices at three spacings
    dz = stack.positions[1] - stack.positions[0]
    assert len({stack.spacing[0], stack.spacing[1], float(dz)}) == 3
    # closed: empty first and last slice, nothing on the image border
    mask = phantom.mask
    assert not mask[0].any() and not mask[-1].any()
    assert not (mask[:, 0].any() or mask[:, -1].any() or mask[:, :, 0].any())
    assert not mask[:, :, -1].any()


@pytest.mark.parametrize(
    "name",
    ["oblique_ellipsoid", "torus", "touching_blobs", "sphere", "straight_cylinder", "moving_disk"],
)
def test_finer_sampling_converges_to_the_analytic_volume(name):
    phantom = make_phantom(name, size=96, spacing=(0.5, 0.45), slice_spacing=0.5)
    assert phantom.voxel_volume == pytest.approx(phantom.volume, rel=0.005)


def test_the_torus_has_a_hole():
    mask = make_phantom("torus").mask
    assert ndimage.label(mask)[1] == 1
    assert euler_number(mask, connectivity=3) == 0  # one body, one tunnel


def test_the_branching_tube_splits_between_slices():
    mask = make_phantom("branching_tube").mask
    counts = [_components(m) for m in mask if m.any()]
    assert counts[0] == 1 and counts[-1] == 2
    # once split it stays split: 1, ..., 1, 2, ..., 2
    assert counts == sorted(counts)
    assert ndimage.label(mask)[1] == 1


def test_the_blobs_touch_only_in_the_middle_slices():
    phantom = touching_blobs()
    counts = [_components(m) for m in phantom.mask if m.any()]
    middle = len(counts) // 2
    assert counts[middle] == 1 and counts[0] == 2 and counts[-1] == 2


def test_the_bent_tube_moves_sideways():
    mask = make_phantom("bent_tube").mask
    centres = [ndimage.center_of_mass(m)[1] for m in mask if m.any()]
    middle = len(centres) // 2
    # the arc bulges towards +x in the middle slices
    assert centres[middle] > centres[0] + 2 and centres[middle] > centres[-1] + 2


def test_the_ellipsoid_is_oblique():
    phantom = oblique_ellipsoid()
    centres = [ndimage.center_of_mass(m) for m in phantom.mask if m.any()]
    # sections drift across the slices (an axis-aligned one would stay centred)
    assert max(c[1] for c in centres) - min(c[1] for c in centres) > 3


def test_phantoms_are_reproducible_and_geometry_is_consistent():
    a, b = make_phantom("torus", size=32), make_phantom("torus", size=32)
    np.testing.assert_array_equal(a.stack.images, b.stack.images)
    assert a.volume == b.volume
    assert a.stack.shape[1:] == (32, 32)
    assert a.volume == pytest.approx(2 * math.pi**2 * (0.26 * 32 * 0.9) * (0.1 * 32 * 0.9) ** 2)


def test_bad_phantom_requests_are_refused():
    with pytest.raises(ParameterError, match="unknown phantom"):
        make_phantom("cube")
    with pytest.raises(ParameterError, match="size"):
        make_phantom("torus", size=4)
    with pytest.raises(ParameterError, match="separation"):
        touching_blobs(separation=0.5)


# --- the surface: level functions --------------------------------------------------------


def _rotation(about_x, about_y):
    a, b = math.radians(about_x), math.radians(about_y)
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    return ry @ rx


def _former_inside(name, size, spacing):
    """The inside tests the five first phantoms had before they had level functions."""
    fov = size * min(spacing)
    if name == "oblique_ellipsoid":
        a, b, c = (f * fov for f in (0.32, 0.18, 0.14))
        rot = _rotation(30.0, 40.0)
        quad = rot @ np.diag([1 / a**2, 1 / b**2, 1 / c**2]) @ rot.T

        def inside(x, y, z):
            p = np.stack([x, y, z], axis=-1)
            return np.einsum("...i,ij,...j->...", p, quad, p) < 1.0

    elif name == "torus":
        big, small, rot = 0.26 * fov, 0.1 * fov, _rotation(35.0, 0.0)

        def inside(x, y, z):
            p = np.stack([x, y, z], axis=-1) @ rot
            rho = np.hypot(p[..., 0], p[..., 1])
            return (rho - big) ** 2 + p[..., 2] ** 2 < small**2

    elif name == "bent_tube":
        big, small, half_angle = 0.3 * fov, 0.09 * fov, math.radians(110.0) / 2
        centre_x = -big * (1 + math.cos(half_angle)) / 2

        def inside(x, y, z):
            u, w = x - centre_x, z
            rho, phi = np.hypot(u, w), np.arctan2(w, u)
            return ((rho - big) ** 2 + y**2 < small**2) & (np.abs(phi) <= half_angle)

    elif name == "branching_tube":
        r, low, high, spread = 0.09 * fov, 0.25 * fov, 0.35 * fov, 0.6
        fork = (low - high) / 2
        bottom, top = fork - low, fork + high

        def inside(x, y, z):
            offset = spread * np.clip(z - fork, 0.0, None)
            left = (x + offset) ** 2 + y**2 < r**2
            right = (x - offset) ** 2 + y**2 < r**2
            return (left | right) & (z >= bottom) & (z <= top)

    else:
        big, d = 0.2 * fov, 0.36 * fov

        def inside(x, y, z):
            a = (x + d / 2) ** 2 + y**2 + z**2 < big**2
            b = (x - d / 2) ** 2 + y**2 + z**2 < big**2
            return a | b

    return inside


FORMER = ["oblique_ellipsoid", "torus", "bent_tube", "branching_tube", "touching_blobs"]
SAMPLINGS = [
    {},
    {"size": 32},
    {"size": 64},
    {"size": 96, "spacing": (0.5, 0.45), "slice_spacing": 0.5},
    {"spacing": (1.0, 1.0), "slice_spacing": 1.0},
]


@pytest.mark.parametrize("options", SAMPLINGS, ids=lambda o: "-".join(map(str, o.values())))
@pytest.mark.parametrize("name", FORMER)
def test_level_below_zero_is_the_former_inside_test_pixel_for_pixel(name, options):
    phantom = make_phantom(name, **options)
    size = options.get("size", 48)
    dy, dx = options.get("spacing", (1.0, 0.9))
    count = len(phantom.stack)
    z = (np.arange(count) - (count - 1) / 2) * options.get("slice_spacing", 1.5)
    x = (np.arange(size) - (size - 1) / 2) * dx
    y = (np.arange(size) - (size - 1) / 2) * dy
    zz, yy, xx = np.meshgrid(z, y, x, indexing="ij")
    former = _former_inside(name, size, (dy, dx))(xx, yy, zz)
    assert former.any()
    np.testing.assert_array_equal(phantom.mask, former)


def _random_points(n, half, seed=0):
    return np.random.default_rng(seed).uniform(-half, half, size=(n, 3))


def test_the_sphere_level_is_its_exact_signed_distance():
    phantom = make_phantom("sphere")
    r = 0.3 * FOV
    points = phantom.centre + _random_points(2000, 1.3 * r)
    exact = np.linalg.norm(points - phantom.centre, axis=1) - r
    np.testing.assert_allclose(phantom.level_at(points), exact, atol=1e-12)
    np.testing.assert_allclose(phantom.truth_distance(points), np.abs(exact), atol=1e-12)
    assert phantom.true_area == pytest.approx(4 * math.pi * r**2)
    assert phantom.volume == pytest.approx(4 / 3 * math.pi * r**3)


def test_the_torus_level_is_its_exact_signed_distance():
    # distance to a torus = distance to its core circle (radius R, in the plane normal to
    # the axis) minus r; the axis is the stacking axis tilted 35 degrees about x
    phantom = make_phantom("torus")
    big, small, t = 0.26 * FOV, 0.1 * FOV, math.radians(35.0)
    axis = np.array([0.0, -math.sin(t), math.cos(t)])
    p = _random_points(3000, big + 2 * small, seed=1)
    along = p @ axis
    across = np.linalg.norm(p - along[:, None] * axis, axis=1)
    exact = np.hypot(across - big, along) - small
    assert (exact < 0).sum() > 100  # inside points too
    np.testing.assert_allclose(phantom.level_at(phantom.centre + p), exact, atol=1e-12)
    # and a brute-force check of the distance: nearest of dense points on the surface
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 900), np.linspace(0, 2 * np.pi, 300))
    rho = big + small * np.cos(v.ravel())
    e1, e2 = np.array([1.0, 0, 0]), np.cross(axis, [1.0, 0, 0])
    surface = (rho * np.cos(u.ravel()))[:, None] * e1 + (rho * np.sin(u.ravel()))[:, None] * e2
    surface += (small * np.sin(v.ravel()))[:, None] * axis
    brute, _ = cKDTree(surface).query(p[:500])
    got = phantom.truth_distance(phantom.centre + p[:500])
    assert np.all(got <= brute + 1e-9) and np.all(brute - got < 0.08)


def test_the_straight_cylinder_level_is_zero_on_its_surface_and_a_distance_off_it():
    phantom = make_phantom("straight_cylinder")
    r, h = 0.23 * FOV, 0.59 * FOV
    rng = np.random.default_rng(2)
    t = rng.uniform(0, 2 * np.pi, 500)
    side = np.column_stack([r * np.cos(t), r * np.sin(t), rng.uniform(-h / 2, h / 2, 500)])
    rad = r * np.sqrt(rng.uniform(0, 1, 500))
    cap = np.column_stack([rad * np.cos(t), rad * np.sin(t), np.full(500, h / 2)])
    for points in (side, cap):
        assert np.abs(phantom.level_at(phantom.centre + points)).max() < 1e-12
    # off the surface, by hand: beyond the rim, above the cap, inside near the side
    cases = {(r + 3, 0, h / 2 + 4): 5.0, (0, 0, h / 2 + 2): 2.0, (r - 1, 0, 0): -1.0}
    for point, expected in cases.items():
        got = phantom.level_at(phantom.centre + np.array([point]))[0]
        assert got == pytest.approx(expected, abs=1e-12)


def test_every_level_is_1_lipschitz_and_zero_between_inside_and_outside_pixels():
    for name in PHANTOMS:
        phantom = make_phantom(name)
        p = phantom.centre + _random_points(4000, 0.5 * FOV, seed=3)
        q = p + np.random.default_rng(4).normal(scale=0.7, size=p.shape)
        change = np.abs(phantom.level_at(p) - phantom.level_at(q))
        assert np.all(change <= np.linalg.norm(p - q, axis=1) * (1 + 1e-9)), name
        # |level| never exceeds the distance, where the distance is known exactly
        if phantom.exact_distance is not None:
            assert np.all(np.abs(phantom.level_at(p)) <= phantom.truth_distance(p) + 1e-9)


def test_world_points_are_placed_by_the_stack_geometry():
    phantom = make_phantom("sphere", size=32)
    stack = phantom.stack
    # the middle pixel of the middle slice is the sphere's centre
    middle = stack.to_world(np.array([[15.5, 15.5, stack.positions[-1] / 2]]))
    np.testing.assert_allclose(middle[0], phantom.centre, atol=1e-12)
    # the mask's own surface, meshed in world mm the way fracrecon meshes, is near the truth
    phase = np.where(phantom.mask, 1.0, -1.0)
    mesh = phase_to_mesh(phase, stack.positions, stack)
    near = surface_error(mesh, phantom.truth_distance, sample_spacing=0.3)
    moved = mesh.copy()
    moved.apply_translation([0.9, 0.0, 0.0])  # one pixel off
    off = surface_error(moved, phantom.truth_distance, sample_spacing=0.3)
    assert near.rms < 0.5 and off.rms > near.rms + 0.15


# --- the new phantoms ---------------------------------------------------------------------


def _disks(mask):
    return [(k, m) for k, m in enumerate(mask) if m.any()]


def test_the_moving_disk_moves_more_than_its_diameter_between_slices():
    phantom = make_phantom("moving_disk")
    diameter = 2 * 0.07 * FOV
    dy, dx = phantom.stack.spacing
    disks = _disks(phantom.mask)
    assert len(disks) >= 5
    for (k, a), (j, b) in zip(disks, disks[1:], strict=False):
        assert j == k + 1 and ndimage.label(a)[1] == 1
        assert not (a & b).any()  # consecutive disks do not overlap
        shift = np.subtract(ndimage.center_of_mass(b), ndimage.center_of_mass(a)) * (dy, dx)
        assert np.hypot(*shift) > diameter
        # and the disk itself is the expected size: pi r^2 within 15% at ~32 pixels
        assert a.sum() * dx * dy == pytest.approx(math.pi * (diameter / 2) ** 2, rel=0.15)


def test_the_moving_disk_exact_distance_is_zero_on_it_and_never_beats_brute_force():
    phantom = make_phantom("moving_disk")
    r, h, slope = 0.07 * FOV, 0.243 * FOV, math.tan(math.radians(78.0))
    u = np.array([1.0, 1.0]) / math.sqrt(2)
    w = np.array([-u[1], u[0]])

    def side(t, s):
        return np.column_stack(
            [(slope * s + r * np.cos(t))[:, None] * u + (r * np.sin(t))[:, None] * w, s]
        )

    def cap(rad, t, end):
        xy = (slope * end + rad * np.cos(t))[:, None] * u + (rad * np.sin(t))[:, None] * w
        return np.column_stack([xy, np.full(len(t), end)])

    rng = np.random.default_rng(5)
    on = np.vstack(
        [
            side(rng.uniform(0, 2 * np.pi, 400), rng.uniform(-h / 2, h / 2, 400)),
            cap(r * np.sqrt(rng.uniform(0, 1, 200)), rng.uniform(0, 2 * np.pi, 200), h / 2),
        ]
    )
    assert phantom.truth_distance(phantom.centre + on).max() < 1e-9
    assert np.abs(phantom.level_at(phantom.centre + on)).max() < 1e-9
    # dense samples of the surface: their nearest is an upper bound of the exact distance
    t, s = (
        a.ravel()
        for a in np.meshgrid(np.linspace(0, 2 * np.pi, 720), np.linspace(-h / 2, h / 2, 400))
    )
    rad, ang = (
        a.ravel() for a in np.meshgrid(np.linspace(0, r, 60), np.linspace(0, 2 * np.pi, 360))
    )
    dense = np.vstack([side(t, s), cap(rad, ang, h / 2), cap(rad, ang, -h / 2)])
    p = on[rng.integers(0, len(on), 1500)] + rng.normal(scale=1.5, size=(1500, 3))
    brute, _ = cKDTree(dense).query(p)
    exact = phantom.truth_distance(phantom.centre + p)
    assert np.all(exact <= brute + 1e-9)
    assert np.max(brute - exact) < 0.08  # the dense samples are ~0.1 mm apart along the side
    assert phantom.volume == pytest.approx(math.pi * r**2 * h)


def test_the_moving_disk_area_is_the_area_of_its_fine_polygon():
    phantom = make_phantom("moving_disk")
    r, h, slope = 0.07 * FOV, 0.243 * FOV, math.tan(math.radians(78.0))
    n = 4000  # a prism over a 4000-gon: its area is below the true area by ~(pi / n)^2
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    bottom = np.column_stack([r * np.cos(t) - slope * h / 2, r * np.sin(t), np.full(n, -h / 2)])
    top = bottom + [slope * h, 0, h]
    rim = np.arange(n)
    faces = np.vstack(
        [
            np.column_stack([rim, (rim + 1) % n, n + rim]),
            np.column_stack([(rim + 1) % n, n + (rim + 1) % n, n + rim]),
        ]
    )
    lateral = trimesh.Trimesh(np.vstack([bottom, top]), faces, process=False).area
    assert lateral + 2 * math.pi * r**2 == pytest.approx(phantom.true_area, rel=1e-5)


def test_the_straight_cylinder_has_one_disk_on_every_inner_slice():
    phantom = make_phantom("straight_cylinder")
    disks = _disks(phantom.mask)
    first = disks[0][1]
    assert all(np.array_equal(m, first) for _, m in disks)
    # the ends are half-way between slices: the slice count times dz is the height
    dz = phantom.stack.positions[1] - phantom.stack.positions[0]
    assert len(disks) * dz == pytest.approx(0.59 * FOV, abs=0.02)
    assert [k for k, _ in disks] == list(range(1, len(phantom.stack) - 1))
    r = 0.23 * FOV
    assert phantom.volume == pytest.approx(math.pi * r**2 * 0.59 * FOV)


# --- the reference surface ---------------------------------------------------------------


@functools.cache
def _default(name):
    """One default phantom per name, so that its reference surface is built once."""
    return make_phantom(name)


def _near_surface(phantom, n=6000, width=3.0, seed=6):
    rng = np.random.default_rng(seed)
    on = phantom.reference_surface().sample(n, seed=seed)
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    return on + direction * rng.uniform(-width, width, size=(n, 1))


def test_the_reference_distance_agrees_with_the_closed_form_on_the_sphere():
    phantom = _default("sphere")
    points = _near_surface(phantom)
    exact = phantom.truth_distance(points)
    reference = phantom.reference_distance(points)
    assert np.abs(reference - exact).max() <= REFERENCE_TOLERANCE
    assert np.abs(reference - exact).max() > REFERENCE_TOLERANCE / 10  # it is not the same path


def test_the_reference_distance_is_within_the_edge_tolerance_at_the_cylinder_rims():
    phantom = _default("straight_cylinder")
    points = _near_surface(phantom)
    error = np.abs(phantom.reference_distance(points) - phantom.truth_distance(points))
    assert error.max() <= REFERENCE_EDGE_TOLERANCE
    assert error.max() > REFERENCE_EDGE_TOLERANCE / 2  # marching cubes does cut the rims
    # the smooth bound holds for the points whose nearest surface point is 0.5 mm or more
    # from a rim: all but those in the corner quadrants (rho > r - 0.5, |z| > h / 2 - 0.5)
    q = phantom.to_frame(points)
    corner = (np.hypot(q[:, 0], q[:, 1]) > 0.23 * FOV - 0.5) & (np.abs(q[:, 2]) > 0.295 * FOV - 0.5)
    assert error[~corner].max() <= REFERENCE_TOLERANCE
    assert corner.mean() < 0.1


@pytest.mark.parametrize(
    ("name", "rel"),
    [
        ("sphere", 2e-4),
        ("torus", 3e-4),
        ("oblique_ellipsoid", 5e-4),  # Legendre's formula
        ("touching_blobs", 4e-3),  # marching cubes fills the crease a little
        ("bent_tube", 6e-3),  # and cuts the rims
        ("straight_cylinder", 6e-3),
    ],
)
def test_the_analytic_area_is_the_area_of_the_reference_surface(name, rel):
    phantom = _default(name)
    area = phantom.reference_surface().area
    assert area == pytest.approx(phantom.true_area, rel=rel)


def test_the_branching_tube_has_no_closed_form_area_but_a_reference():
    phantom = make_phantom("branching_tube", size=32)
    assert phantom.true_area is None and phantom.exact_distance is None
    mesh = phantom.reference_surface()
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(phantom.volume, rel=0.01)
    # the reference's distances are those of its own vertices: zero
    assert phantom.truth_distance(mesh.vertices[:200]).max() < 1e-9


def test_reference_requests_are_checked():
    phantom = make_phantom("touching_blobs", size=32)
    with pytest.raises(ParameterError, match="step"):
        phantom.reference_surface(step=-1.0)
    with pytest.raises(ParameterError, match="grid points"):
        phantom.reference_surface(step=0.005)
    with pytest.raises(ParameterError, match=r"\(N, 3\)"):
        phantom.truth_distance(np.zeros((4, 2)))


# --- issue 23: the rib cage and the vessel tree --------------------------------------------

STUDY = {"spacing": (1.0, 1.0), "slice_spacing": 1.0}  # docs/make_surface_study.py's sampling


def _ribs(phantom_fov):
    """The default ribs in the frame of a phantom of field of view ``phantom_fov`` (mm):
    (side, tilt, height, bend, span, radius), angles in radians."""
    scale = phantom_fov / phantoms._RIB_FOV
    return [
        (side, math.radians(tilt), h * scale, bend * scale, math.radians(span), r * scale)
        for side, tilt, h, bend, span, r in phantoms._RIBS
    ]


def _rib_surface(rib, n, rng):
    """``n`` points on a rib's tube and ``n`` on its end caps, with their outward normals."""
    side, tilt, height, bend, span, radius = rib
    e1 = np.array([side, 0.0, 0.0])
    e2 = np.array([0.0, math.cos(tilt), math.sin(tilt)])
    normal = np.cross(e1, e2)
    centre = np.array([0.0, 0.0, height])

    def arc(psi):
        return centre + bend * (np.cos(psi)[:, None] * e1 + np.sin(psi)[:, None] * e2)

    psi, phi = rng.uniform(-span / 2, span / 2, n), rng.uniform(0, 2 * np.pi, n)
    radial = np.cos(psi)[:, None] * e1 + np.sin(psi)[:, None] * e2
    tube_normal = np.cos(phi)[:, None] * radial + np.sin(phi)[:, None] * normal
    tube = arc(psi) + radius * tube_normal
    # caps: directions on the far side of each end's plane
    ends = rng.choice([-1.0, 1.0], n) * span / 2
    tangent = np.sign(ends)[:, None] * (
        -np.sin(ends)[:, None] * e1 + np.cos(ends)[:, None] * e2
    )  # pointing out of the arc
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    direction *= np.sign(np.einsum("ij,ij->i", direction, tangent))[:, None]
    cap = arc(ends) + radius * direction
    return np.vstack([tube, cap]), np.vstack([tube_normal, direction])


def test_the_rib_cage_level_is_zero_on_its_tubes_and_an_exact_distance_off_them():
    phantom = make_phantom("rib_cage")
    rng = np.random.default_rng(11)
    for rib in _ribs(96 * 0.9):
        on, normal = _rib_surface(rib, 400, rng)
        assert np.abs(phantom.level_at(phantom.centre + on)).max() < 1e-9
        # along the normal, in by up to half the radius and out by up to 1.4 mm, less
        # than half the gap to the next rib (3.07 mm or more)
        t = rng.uniform(-rib[5] / 2, 1.4, len(on))
        points = phantom.centre + on + t[:, None] * normal
        np.testing.assert_allclose(phantom.level_at(points), t, atol=1e-9)
        np.testing.assert_allclose(phantom.truth_distance(points), np.abs(t), atol=1e-9)


def test_the_rib_cage_volume_and_area_are_pappus_plus_the_round_ends():
    phantom = make_phantom("rib_cage")
    ribs = _ribs(96 * 0.9)
    volume = sum(math.pi * r**2 * R * t + 4 / 3 * math.pi * r**3 for *_, R, t, r in ribs)
    assert phantom.volume == pytest.approx(volume, rel=1e-12)
    # the sampling converges on it: -0.48% at the default sampling (the test above holds
    # it to 1.5%), +0.013% measured on 0.6 mm voxels
    fine = make_phantom("rib_cage", size=144, spacing=(0.6, 0.6), slice_spacing=0.6)
    assert fine.voxel_volume == pytest.approx(fine.volume, rel=0.002)
    # the area against a reference surface (0.15% short measured: tubes of 1.0 to 1.7 mm
    # radius at this size, cut by marching cubes at 0.2 mm)
    small = make_phantom("rib_cage", size=48)
    assert small.reference_surface().area == pytest.approx(small.true_area, rel=3e-3)


@pytest.mark.parametrize("options", [{}, STUDY], ids=["default", "study"])
def test_the_ribs_are_separate_bodies_each_crossing_the_slices_at_its_own_angle(options):
    phantom = make_phantom("rib_cage", **options)
    labels, count = ndimage.label(phantom.mask)
    assert count == len(phantoms._RIBS) == phantom.bodies
    # each body is one rib: a blob whose centre slides 1 / tan(tilt) mm along y per mm up
    dy, _ = phantom.stack.spacing
    slopes = []
    for body in range(1, count + 1):
        z, y = [], []
        for k in np.flatnonzero((labels == body).any(axis=(1, 2))):
            z.append(phantom.stack.positions[k])
            y.append(ndimage.center_of_mass(labels[k] == body)[0] * dy)
        slopes.append(np.polyfit(z, y, 1)[0])
    tilts = sorted(math.degrees(math.atan(1 / abs(s))) for s in slopes)
    expected = sorted(rib[1] for rib in phantoms._RIBS)
    np.testing.assert_allclose(tilts, expected, atol=1.5)
    assert min(np.diff(expected)) >= 3  # each rib its own angle


def test_the_ribs_are_apart_and_ribs_that_touch_are_refused():
    ribs = _ribs(96.0)
    arcs = [phantoms._arc_points(*rib[:5], 0.05) for rib in ribs]
    gaps = [
        cKDTree(arcs[j]).query(arcs[i])[0].min() - ribs[i][5] - ribs[j][5]
        for i in range(len(ribs))
        for j in range(i + 1, len(ribs))
    ]
    assert min(gaps) > 3.3  # mm, at the study's 96 mm field of view (3.41 measured)
    close = ((-1, 30.0, 0.0, 38.0, 110.0, 3.0), (-1, 30.0, 5.0, 38.0, 110.0, 3.0))
    with pytest.raises(ParameterError, match="overlap"):
        phantoms.rib_cage(ribs=close)
    apart = ((-1, 30.0, 0.0, 38.0, 110.0, 3.0), (-1, 30.0, 9.0, 38.0, 110.0, 3.0))
    assert phantoms.rib_cage(ribs=apart).bodies == 2
    with pytest.raises(ParameterError, match="bend radius"):
        phantoms.rib_cage(ribs=((1, 30.0, 0.0, 2.0, 110.0, 3.0),))
    with pytest.raises(ParameterError, match="at least one rib"):
        phantoms.rib_cage(ribs=())


def _vessels(phantom_fov):
    scale = phantom_fov / phantoms._TREE_FOV
    return [(np.array(a) * scale, np.array(b) * scale, r * scale) for a, b, r in phantoms._VESSELS]


def _capsule_signed(points, capsule):
    a, b, r = capsule
    d = b - a
    t = np.clip((points - a) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(points - a - t[:, None] * d, axis=1) - r


def _vessel_surface(capsules, n, rng):
    """Points on the vessels' sides and ends that are on the tree's surface (outside every
    other vessel by 0.5 mm), their outward normals, and each point's other vessels'
    nearest signed distance."""
    points, normals, clear = [], [], []
    for i, (a, b, r) in enumerate(capsules):
        d = b - a
        u = d / np.linalg.norm(d)
        e1 = np.cross(u, [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(u, e1)
        phi = rng.uniform(0, 2 * np.pi, n)
        side = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
        direction = rng.normal(size=(n, 3))
        direction /= np.linalg.norm(direction, axis=1)[:, None]
        towards = np.einsum("ij,j->i", direction, u)
        end = np.where((towards > 0)[:, None], b, a)
        on = np.vstack([a + rng.uniform(0, 1, (n, 1)) * d + r * side, end + r * direction])
        normal = np.vstack([side, direction])
        others = [c for j, c in enumerate(capsules) if j != i]
        nearest = np.min([_capsule_signed(on, c) for c in others], axis=0)
        keep = nearest > 0.5
        points.append(on[keep])
        normals.append(normal[keep])
        clear.append(i * np.ones(keep.sum(), int))
    return np.vstack(points), np.vstack(normals), np.concatenate(clear)


def test_the_vessel_tree_level_is_zero_on_its_surface_and_its_truth_distance_is_right():
    phantom = _default("vessel_tree")
    capsules = _vessels(48 * 0.9)
    rng = np.random.default_rng(12)
    on, normal, owner = _vessel_surface(capsules, 800, rng)
    assert len(on) > 5000
    assert np.abs(phantom.level_at(phantom.centre + on)).max() < 1e-9
    # along the normal: out by up to 1.5 mm, in by up to 0.4 of the radius, where the
    # ball of that radius round the point meets no other vessel, so the distance is |t|
    radii = np.array([capsules[i][2] for i in owner])
    t = rng.uniform(-0.4, 1.0, len(on)) * np.where(rng.uniform(size=len(on)) < 0.5, radii, 1.5)
    points = on + t[:, None] * normal
    others = np.array(
        [
            min(_capsule_signed(p[None], c)[0] for j, c in enumerate(capsules) if j != i)
            for p, i in zip(points, owner, strict=True)
        ]
    )
    keep = others > np.abs(t) + 0.1
    assert keep.sum() > 4000
    got = phantom.truth_distance(phantom.centre + points[keep])
    # the reference surface's error on smooth parts, 0.4 step^2 / rho, rho the thinnest
    # radius (1.53 mm): 0.0105 mm (0.0087 measured)
    tolerance = 0.4 * phantoms.REFERENCE_STEP**2 / min(c[2] for c in capsules)
    assert np.abs(got - np.abs(t[keep])).max() <= tolerance
    np.testing.assert_allclose(phantom.level_at(phantom.centre + points[keep]), t[keep], atol=1e-9)


def test_the_vessel_tree_volume_is_the_capsules_less_their_overlaps():
    phantom = make_phantom("vessel_tree", **STUDY)
    capsules = _vessels(48.0)
    alone = sum(
        math.pi * r**2 * np.linalg.norm(b - a) + 4 / 3 * math.pi * r**3 for a, b, r in capsules
    )
    assert 0.1 * alone < alone - phantom.volume < 0.2 * alone  # the joints overlap
    # the whole tree's chords integrated on a coarser lattice agree (2e-5 measured)
    step = 0.05
    x, y = (np.arange(-17, 17, step) + step / 2 for _ in range(2))
    xx, yy = (v.ravel() for v in np.meshgrid(x, y, indexing="ij"))
    union = phantoms._union_length(phantoms._capsule_chords(capsules, xx, yy)).sum() * step**2
    assert union == pytest.approx(phantom.volume, rel=1e-4)
    # and a 0.25 mm voxel count: -0.03% measured; the count's error falls as the voxel
    # size squared (-0.15% at 0.5 mm), so 0.1% is three times what this grid should miss
    fine = make_phantom("vessel_tree", size=192, spacing=(0.25, 0.25), slice_spacing=0.25)
    assert fine.voxel_volume == pytest.approx(fine.volume, rel=1e-3)
    assert fine.volume == pytest.approx(phantom.volume, rel=1e-9)


def test_the_capsule_overlap_is_exact_where_it_is_known():
    # two capsules end to end on one line overlap in the ball at their joint
    a, b, c, r = np.array([0.0, 0, 0]), np.array([6.0, 3, 8]), np.array([12.0, 6, 16]), 2.0
    overlap = phantoms._capsule_overlap([(a, b, r), (b, c, r)], phantoms._OVERLAP_STEP * r)
    assert overlap == pytest.approx(4 / 3 * math.pi * r**3, abs=0.02)  # -0.010 measured
    apart = phantoms._capsule_overlap([(a, b, r), (a + 10, b + 10, r)], 0.05)
    assert apart == 0.0
    # a capsule along the stack and one across it: their chords are still exact
    for axis in ([0.0, 0, 5], [3.0, 4, 0]):
        x = np.arange(-8, 12, 0.02) + 0.01
        xx, yy = (v.ravel() for v in np.meshgrid(x, x, indexing="ij"))
        chords = phantoms._capsule_chords([(a, a + np.array(axis), r)], xx, yy)
        length = phantoms._union_length(chords).sum() * 0.02**2
        assert length == pytest.approx(math.pi * r**2 * 5 + 4 / 3 * math.pi * r**3, rel=5e-4)


@pytest.mark.parametrize(
    ("keep", "heights"), [(4, [1.5, 2.5, 2.5, 3.5]), (8, [2.5, 3.5, 5.5, 6.5])]
)
def test_the_vessel_tree_is_one_body_whose_ends_lie_between_kept_slices(keep, heights):
    phantom = make_phantom("vessel_tree", **STUDY)
    mask = phantom.mask
    assert ndimage.label(mask)[1] == 1 == phantom.bodies
    z = phantom.stack.positions - phantom.stack.positions[-1] / 2  # the frame's heights
    kept = z[::keep]  # every K-th slice from the first, as the study keeps them
    starts = {tuple(a) for a, _, _ in phantoms._VESSELS}
    tips = [(np.array(b), r) for _, b, r in phantoms._VESSELS if tuple(b) not in starts]
    dy, dx = phantom.stack.spacing
    rows, columns = np.indices(mask.shape[1:])
    above = []
    for end, radius in tips:
        top = end[2] + radius
        below = int(np.searchsorted(kept, top)) - 1
        above.append(top - kept[below])
        # the branch is in the kept slice below its top and not in the one above
        near = (
            np.hypot(
                (columns - (mask.shape[2] - 1) / 2) * dx - end[0],
                (rows - (mask.shape[1] - 1) / 2) * dy - end[1],
            )
            < 3 * radius
        )
        assert (mask[keep * below] & near).any()
        assert not (mask[keep * (below + 1)] & near).any()
    # every end strictly inside a gap, half-way between two of the 1 mm slices
    np.testing.assert_allclose(sorted(above), heights, atol=1e-9)


def test_the_vessel_tree_has_no_closed_form_area_and_refuses_bad_vessels():
    phantom = _default("vessel_tree")
    assert phantom.true_area is None and phantom.exact_distance is None
    mesh = phantom.reference_surface()
    assert mesh.is_watertight and mesh.body_count == 1
    assert mesh.volume == pytest.approx(phantom.volume, rel=0.005)
    with pytest.raises(ParameterError, match="distinct"):
        phantoms.vessel_tree(vessels=(((0.0, 0, 0), (0.0, 0, 0), 2.0),))
    with pytest.raises(ParameterError, match="at least one vessel"):
        phantoms.vessel_tree(vessels=())
    for name in ("vessel_tree", "rib_cage"):  # before any work on the shape
        with pytest.raises(ParameterError, match="size"):
            make_phantom(name, size=4)
        with pytest.raises(ParameterError, match="positive"):
            make_phantom(name, spacing=(1.0, 0.0))
