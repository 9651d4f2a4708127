"""The solver against exact truths: Fourier symbols, amplification factors, invariants."""

import math

import numpy as np
import pytest
import scipy.fft
from scipy import ndimage

from fracrecon.errors import ParameterError
from fracrecon.solver import (
    FLOAT32_FLOOR,
    PAPER_CELL,
    SolverParameters,
    SpectralCH,
    box_planes,
    fractional_laplacian,
    free_energy,
    initial_phase,
    paper_eps,
    solve_gap,
    wavenumbers_squared,
)


def test_paper_eps_is_four_cells_of_tanh_profile():
    # the tanh profile tanh(x / (sqrt(2) eps)) goes from -0.9 to 0.9 over 4 cells
    eps = paper_eps()
    width = 2 * math.sqrt(2) * eps * math.atanh(0.9)
    assert width == pytest.approx(4 * PAPER_CELL, rel=1e-14)
    assert SolverParameters().eps == pytest.approx(eps, rel=0)


def test_wavenumbers_squared_matches_explicit_sum():
    shape, cell = (4, 6, 7), 0.1
    k2 = wavenumbers_squared(shape, cell)
    assert k2.shape == (4, 6, 4)

    def k(p, n):
        p = p if p <= n // 2 else p - n
        return 2 * math.pi * p / (n * cell)

    for r in range(4):
        for q in range(6):
            for p in range(4):
                expected = k(r, 4) ** 2 + k(q, 6) ** 2 + k(p, 7) ** 2
                assert k2[r, q, p] == pytest.approx(expected, rel=1e-13)


@pytest.mark.parametrize("s", [0.25, 0.5, 1.0])
def test_fractional_laplacian_symbol_on_a_plane_wave(s):
    shape, cell = (8, 10, 12), PAPER_CELL
    z, y, x = np.meshgrid(*(np.arange(n) * cell for n in shape), indexing="ij")
    lz, ly, lx = (n * cell for n in shape)
    kvec = (2 * math.pi * 1 / lz, 2 * math.pi * 2 / ly, 2 * math.pi * 3 / lx)
    phi = np.cos(kvec[0] * z + kvec[1] * y + kvec[2] * x)
    kk = sum(v**2 for v in kvec)
    np.testing.assert_allclose(fractional_laplacian(phi, s, cell), kk**s * phi, atol=1e-9 * kk**s)


@pytest.mark.parametrize("s", [0.25, 0.5, 1.0])
def test_single_mode_step_matches_exact_amplification(s):
    # phi0 = A cos(theta): phi0^3 - 3 phi0 = (3A^3/4 - 3A) cos(theta) + (A^3/4) cos(3 theta)
    params = SolverParameters(s=s, dt=0.05)
    shape = (4, 4, 16)
    m, amp = 2, 0.3
    x = np.arange(shape[2]) * params.cell
    lx = shape[2] * params.cell
    theta = 2 * math.pi * m * x / lx
    phi0 = np.broadcast_to(amp * np.cos(theta), shape).copy()
    k1 = (2 * math.pi * m / lx) ** 2
    k3 = 9 * k1

    def denom(k):
        return 1 + params.dt * k * (2 + params.eps**2 * k**s)

    a1 = (amp - params.dt * k1 * (0.75 * amp**3 - 3 * amp)) / denom(k1)
    a3 = (-params.dt * k3 * 0.25 * amp**3) / denom(k3)
    expected = a1 * np.cos(theta) + a3 * np.cos(3 * theta)
    out = SpectralCH(shape, params).step(phi0)
    np.testing.assert_allclose(out, np.broadcast_to(expected, shape), atol=1e-13)


def _dense_laplacian_1d(n, length):
    """Spectral second derivative as a dense matrix, from an explicit DFT matrix."""
    j = np.arange(n)
    dft = np.exp(-2j * np.pi * np.outer(j, j) / n)
    p = np.where(j <= n // 2, j, j - n)
    k2 = (2 * np.pi * p / length) ** 2
    return np.real(np.linalg.inv(dft) @ np.diag(-k2) @ dft)


def test_s1_step_equals_classic_cahn_hilliard_step_with_dense_operator():
    params = SolverParameters(s=1.0, dt=0.1)
    shape = (4, 6, 8)
    rng = np.random.default_rng(3)
    phi = 0.2 * rng.standard_normal(shape)
    lap = np.zeros((phi.size, phi.size))
    eyes = [np.eye(n) for n in shape]
    for axis, n in enumerate(shape):
        factors = list(eyes)
        factors[axis] = _dense_laplacian_1d(n, n * params.cell)
        lap += np.kron(np.kron(factors[0], factors[1]), factors[2])
    eye = np.eye(phi.size)
    v = phi.reshape(-1)
    # (x - phi)/dt = Lap(phi^3 - 3 phi + 2 x - eps^2 Lap x)
    lhs = eye - params.dt * lap @ (2 * eye - params.eps**2 * lap)
    rhs = v + params.dt * lap @ (v**3 - 3 * v)
    expected = np.linalg.solve(lhs, rhs).reshape(shape)
    np.testing.assert_allclose(SpectralCH(shape, params).step(phi), expected, atol=1e-10)


@pytest.mark.parametrize("s", [0.5, 1.0])
def test_mass_is_conserved_on_the_periodic_box(s):
    params = SolverParameters(s=s)
    rng = np.random.default_rng(0)
    phi = -0.3 + 0.4 * rng.standard_normal((12, 16, 16))
    mass0 = phi.mean()
    ch = SpectralCH(phi.shape, params)
    for _ in range(300):
        phi = ch.step(phi)
    assert abs(phi.mean() - mass0) < 1e-12
    assert phi.std() > 0.05  # it did evolve: phases separated, not flattened


@pytest.mark.parametrize("s", [0.25, 0.5, 1.0])
def test_discrete_energy_does_not_increase(s):
    params = SolverParameters(s=s)
    rng = np.random.default_rng(1)
    phi = 0.1 * rng.standard_normal((8, 24, 24))
    ch = SpectralCH(phi.shape, params)
    energies = [free_energy(phi, params)]
    for _ in range(200):
        phi = ch.step(phi)
        energies.append(free_energy(phi, params))
    steps = np.diff(energies)
    assert np.all(steps <= 1e-14 * abs(energies[0]))
    assert energies[-1] < energies[0] - 1e-3  # and it really decreased


def test_free_energy_of_constant_and_plane_wave():
    params = SolverParameters(s=0.5)
    assert free_energy(np.ones((4, 4, 4)), params) == pytest.approx(0.0, abs=1e-15)
    shape = (4, 4, 16)
    x = np.arange(16) * params.cell
    k = 2 * math.pi / (16 * params.cell)
    a = 0.5
    phi = np.broadcast_to(a * np.cos(k * x), shape)
    # mean F = mean((a^2 cos^2 - 1)^2)/4 = (1 - a^2 + 3 a^4 / 8) / 4
    # gradient term: eps^2/2 k^{2s} a^2/2
    expected = (1 - a**2 + 3 * a**4 / 8) / 4 + 0.5 * params.eps**2 * k ** (2 * params.s) * a**2 / 2
    assert free_energy(phi, params) == pytest.approx(expected, rel=1e-12)


def _disk(n, x0, y0, r):
    c = (np.arange(n) + 0.5) / n
    x, y = np.meshgrid(c, c)
    return np.where((x - x0) ** 2 + (y - y0) ** 2 < r**2, 1.0, -1.0)


def test_first_step_applies_slice_reset_and_dummy_space_exactly():
    params = SolverParameters(s=0.5, nh=4, nz=11, max_iter=1, alpha=0.3)
    bottom, top = _disk(16, 0.4, 0.5, 0.25), _disk(16, 0.6, 0.5, 0.25)
    kb = (11 - 5) // 2
    kt = kb + 4
    phi = np.empty((11, 16, 16))
    phi[kb : kt + 1] = [(1 - t) * bottom + t * top for t in np.linspace(0, 1, 5)]
    phi[:kb] = bottom
    phi[kt + 1 :] = top
    new = SpectralCH(phi.shape, params).step(phi)
    new[kt] = 0.3 * top + 0.7 * (2 * new[kt - 1] - new[kt - 2])
    new[kb] = 0.3 * bottom + 0.7 * (2 * new[kb + 1] - new[kb + 2])
    sol = solve_gap(bottom, top, params)
    np.testing.assert_allclose(sol.phase, new[kb : kt + 1], atol=1e-13)
    assert sol.report.iterations == 1 and sol.report.stopped_by == "max_iter"
    assert sol.report.final_update == pytest.approx(
        np.abs(new[kb : kt + 1] - phi[kb : kt + 1]).max()
    )


def test_initial_phase_is_linear_blend():
    bottom, top = -np.ones((2, 3)), np.ones((2, 3))
    phase = initial_phase(bottom, top, 4)
    np.testing.assert_allclose(phase[:, 0, 0], [-1, -0.5, 0, 0.5, 1])


def test_straight_cylinder_stays_a_cylinder():
    # the paper's Figure 4 case at s = 1: one body, every plane a centred disk. The classic
    # equation thins the middle (the slices pin only the ends), so the area is bounded, not equal.
    disk = _disk(64, 0.5, 0.5, 0.2)
    sol = solve_gap(disk, disk, SolverParameters(s=1.0, nh=10), workers=1)
    assert sol.report.stopped_by == "tol"
    assert ndimage.label(sol.phase > 0)[1] == 1
    area0 = (disk > 0).sum()
    for plane in sol.phase:
        inside = plane > 0
        area = inside.sum()
        assert 0.75 * area0 <= area <= area0
        rows, cols = np.nonzero(inside)
        assert abs(rows.mean() - 31.5) < 0.25 and abs(cols.mean() - 31.5) < 0.25
        # a disk: its bounding box is as tall as wide and its area fills pi/4 of it
        height, width = np.ptp(rows) + 1, np.ptp(cols) + 1
        assert height == width
        assert area == pytest.approx(np.pi / 4 * height * width, rel=0.1)


def test_stopping_test_fires_on_constant_update_and_cap_is_reported():
    disk = _disk(16, 0.5, 0.5, 0.3)
    loose = solve_gap(disk, disk, SolverParameters(nh=4, tol=10.0))
    assert loose.report.iterations == 2 and loose.report.stopped_by == "tol"
    capped = solve_gap(disk, -disk, SolverParameters(nh=4, tol=0.0, max_iter=7))
    assert capped.report.iterations == 7 and not capped.report.converged


def test_float32_solve_stops_at_the_rounding_floor_and_tracks_float64():
    # the paper's test fires early in float32 (updates are quantised); the floor test does not
    bottom, top = _disk(64, 0.4, 0.5, 0.2), _disk(64, 0.6, 0.5, 0.2)
    a = solve_gap(bottom, top, SolverParameters())
    b = solve_gap(bottom, top, SolverParameters(dtype="float32"))
    assert a.report.stopped_by == "tol" and b.report.stopped_by == "floor"
    assert b.report.final_update < FLOAT32_FLOOR
    assert np.abs(a.phase - b.phase).max() < 1e-3
    assert np.array_equal(a.phase > 0, b.phase > 0)


def test_default_box_is_fft_friendly_and_holds_slab_and_dummy():
    for nh in range(2, 40):
        nz = box_planes(nh)
        assert nz >= nh + 3 and nz == scipy.fft.next_fast_len(nh + 3, real=True)
        assert SolverParameters(nh=nh).nz == nz


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"s": 0}, "s"),
        ({"s": 1.5}, "s"),
        ({"s": float("nan")}, "s"),
        ({"alpha": 2}, "alpha"),
        ({"dt": -1}, "dt"),
        ({"nh": 1}, "nh"),
        ({"nh": 2.5}, "nh"),
        ({"tol": -1e-3}, "tol"),
        ({"max_iter": -1}, "max_iter"),
        ({"eps": 0}, "eps"),
        ({"nz": 12, "nh": 10}, "nz"),
        ({"dtype": "float16"}, "dtype"),
    ],
)
def test_parameters_are_validated_with_the_name_and_range(kwargs, name):
    with pytest.raises(ParameterError, match=rf"^{name} must be"):
        SolverParameters(**kwargs)


def test_mismatched_slices_are_rejected():
    with pytest.raises(ParameterError, match="one shape"):
        solve_gap(np.ones((4, 4)), np.ones((4, 5)))
    bad = np.ones((4, 4))
    bad[0, 0] = np.nan
    with pytest.raises(ParameterError, match="NaN"):
        solve_gap(bad, np.ones((4, 4)))


@pytest.mark.parametrize(("nz", "kb", "nh"), [(8, 2, 2), (9, 2, 3), (16, 3, 10)])
def test_slab_step_equals_the_plain_step_on_the_planes_the_reset_reads(nz, kb, nh):
    # with dummy planes repeating the slice planes, the structured transforms are exact
    rng = np.random.default_rng(nz)
    kt = kb + nh
    phi = rng.uniform(-1, 1, (nz, 10, 12))
    phi[:kb] = phi[kb]
    phi[kt + 1 :] = phi[kt]
    ch = SpectralCH(phi.shape, SolverParameters(s=0.5, nh=nh, nz=nz))
    plain = ch.step(phi)
    structured = ch.step(phi, slab=(kb, kt))
    lo = kb if nh == 2 else kb + 1
    np.testing.assert_allclose(structured[lo:kt], plain[lo:kt], atol=1e-13)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_slab_step_plane_by_plane_on_big_planes_equals_the_plain_step(dtype):
    # 256x256 planes are transformed one per call into reused buffers; two steps in a row
    # into the same out array must each match the plain step
    nz, kb, nh = 8, 2, 3
    kt = kb + nh
    rng = np.random.default_rng(7)
    phi = rng.uniform(-1, 1, (nz, 256, 256)).astype(dtype)
    phi[:kb] = phi[kb]
    phi[kt + 1 :] = phi[kt]
    ch = SpectralCH(phi.shape, SolverParameters(s=0.5, nh=nh, nz=nz, dtype=dtype))
    assert ch._chunk == 1
    out = np.full(phi.shape, 7.0, dtype=dtype)
    atol = 1e-12 if dtype == "float64" else 2e-5
    for _ in range(2):
        structured = ch.step(phi, slab=(kb, kt), out=out)
        assert structured is out and structured.dtype == np.dtype(dtype)
        np.testing.assert_allclose(structured[kb + 1 : kt], ch.step(phi)[kb + 1 : kt], atol=atol)
    # the planes the step does not fill are left as they were
    assert np.all(out[: kb + 1] == 7.0) and np.all(out[kt:] == 7.0)
    with pytest.raises(ParameterError, match="out must be"):
        ch.step(phi, slab=(kb, kt), out=phi)


def test_zero_steps_give_the_start():
    from fracrecon.solver import initial_phase

    y, x = np.mgrid[:20, :20]
    bottom = np.where((y - 10) ** 2 + (x - 9) ** 2 < 25, 1.0, -1.0)
    top = np.where((y - 10) ** 2 + (x - 11) ** 2 < 30, 1.0, -1.0)
    for init in ("linear", "sdf"):
        params = SolverParameters(nh=4, max_iter=0, init=init)
        solution = solve_gap(bottom, top, params)
        assert solution.report.iterations == 0 and solution.report.stopped_by == "start"
        np.testing.assert_array_equal(solution.phase, initial_phase(bottom, top, 4, params))


@pytest.mark.parametrize("nh", [2, 3, 5])
def test_carried_spectra_are_the_transforms_of_the_reset_planes(nh):
    # the reset done on the step's spectra gives the spectra of the planes it makes in
    # real space, nh = 2 included (there the bottom plane reads the reset top plane)
    from fracrecon.solver import _CarriedSpectra

    rng = np.random.default_rng(nh)
    result = rng.uniform(-1, 1, (nh + 1, 12, 10))  # a step's result on the slab
    (data_bottom, data_top), beta = rng.uniform(-0.5, 0.5, (2, 12, 10)), 0.5
    carry = _CarriedSpectra(nh, data_bottom, data_top, beta)
    assert carry.spectra is None  # nothing carried before the first step
    carry.reset(scipy.fft.rfft2(result))
    new = result.copy()  # the reset as solve_gap makes it, in real space
    new[nh] = beta * (2.0 * new[nh - 1] - new[nh - 2]) + data_top
    new[0] = beta * (2.0 * new[1] - new[2]) + data_bottom
    np.testing.assert_allclose(carry.spectra, scipy.fft.rfft2(new), atol=1e-12)


@pytest.mark.parametrize("iteration", ["plain", "anderson"])
def test_carrying_the_spectra_gives_the_solve_that_transforms_every_step(iteration, monkeypatch):
    # the same iterates as a solve that transforms phi afresh every step (the carry off),
    # also where Anderson mixing changes the iterate outside the step
    from fracrecon import solver

    y, x = np.mgrid[:48, :48]
    bottom = np.where((y - 24) ** 2 + (x - 21) ** 2 < 120, 1.0, -1.0)
    top = np.where((y - 24) ** 2 + (x - 27) ** 2 < 180, 1.0, -1.0)
    params = SolverParameters(s=1.0, nh=4, iteration=iteration)
    carried = solve_gap(bottom, top, params)
    monkeypatch.setattr(solver._CarriedSpectra, "reset", lambda self, result: None)
    fresh = solve_gap(bottom, top, params)
    assert carried.report.iterations == fresh.report.iterations > 50
    np.testing.assert_allclose(carried.phase, fresh.phase, atol=1e-9)
