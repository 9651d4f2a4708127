"""Ground-truth phantoms: analytic volumes against voxel counts, and their topology."""

import math

import numpy as np
import pytest
from scipy import ndimage
from skimage.measure import euler_number

from fracrecon.errors import ParameterError
from fracrecon.phantoms import PHANTOMS, make_phantom, oblique_ellipsoid, touching_blobs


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


@pytest.mark.parametrize("name", ["oblique_ellipsoid", "torus", "touching_blobs"])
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
