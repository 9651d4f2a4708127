r"""Fractional Cahn–Hilliard solver for the gap between two slices.

The model (Choi & Lee, see ``docs/method.md``) is

.. math::

    \partial_t \phi = \Delta\big(F'(\phi) + \varepsilon^2 (-\Delta)^s \phi\big),
    \qquad F'(\phi) = \phi^3 - \phi,\quad 0 < s \le 1,

discretised by linear convex splitting in time and the Fourier spectral method in
space on a periodic box of ``nz x ny x nx`` cubic cells of side ``h``:

.. math::

    \hat\phi^{n+1} = \frac{\hat\phi^n - \Delta t\,K^2\,
        \mathcal{F}[(\phi^n)^3 - 3\phi^n]}
        {1 + \Delta t\,K^2\,(2 + \varepsilon^2 K^{2s})},
    \qquad K^2 = \Big(\tfrac{2\pi p}{L_x}\Big)^2 + \Big(\tfrac{2\pi q}{L_y}\Big)^2
        + \Big(\tfrac{2\pi r}{L_z}\Big)^2 ,

with ``L = n h`` the box lengths, dummy space included. The cube is taken in real
space. The two slices are boundary data, not a fidelity term: the bottom slice sits
on plane ``kb``, the top one on ``kt = kb + nh``; the start is the linear blend of
the two +1/-1 phases; after every step the slice planes are reset by the weighted
average

.. math::

    \phi_{k_t} = \alpha\,\phi^0_{k_t} + (1-\alpha)(2\phi_{k_t-1} - \phi_{k_t-2}),\qquad
    \phi_{k_b} = \alpha\,\phi^0_{k_b} + (1-\alpha)(2\phi_{k_b+1} - \phi_{k_b+2}),

and every plane above ``kt`` (below ``kb``) is set to the top (bottom) slice plane,
so the periodic transform does not couple the two slices directly. The iteration
stops when ``| ||phi^{n+1}-phi^n||_inf - ||phi^n-phi^{n-1}||_inf | < tol`` (the
paper's test; in float32, when the update falls below the rounding floor), after
``max_iter`` steps, or, with ``flow_time`` set, once the flow has run that long
(``ceil(flow_time / dt)`` steps: a short flow from the start instead of the steady state).

This module is pure numpy + scipy.fft: no I/O, no printing.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import scipy.fft

from .errors import ParameterError
from .start import START_END_DEPTH, START_SLICES, STARTS, signed_distance  # noqa: F401 (re-export)

__all__ = [
    "PAPER_CELL",
    "INTERFACE_STRETCH",
    "interface_eps",
    "paper_eps",
    "SolverParameters",
    "GapReport",
    "GapSolution",
    "SpectralCH",
    "wavenumbers_squared",
    "fractional_laplacian",
    "free_energy",
    "initial_phase",
    "slice_phase",
    "start_distance",
    "kept_start_distance",
    "AndersonMixer",
    "solve_gap",
    "solve_memory",
    "box_planes",
]

#: The paper's cell: the unit square with 64 cells a side.
PAPER_CELL = 1.0 / 64.0

#: Starts of the iteration: the names of :data:`fracrecon.start.STARTS`. The slices a
#: start interpolates through (:data:`~fracrecon.start.START_SLICES`) and the depth of
#: its dome where the shape ends (:data:`~fracrecon.start.START_END_DEPTH`) are the
#: start module's too.
INITS = tuple(STARTS)

#: What a gap where the shape ends (one slice empty or full) gets: the flow, as between
#: any two slices (the paper), or its start as it is.
ENDS = ("flow", "start")

#: Iteration schemes: the paper's fixed-point iteration, or Anderson mixing of it.
ITERATIONS = ("plain", "anderson")

#: Anderson mixing starts once the plain update falls below this: the first steps move
#: whole interface cells, and mixing them can land on another of the (pinned) steady
#: states of a sharp interface instead of the plain iteration's.
ANDERSON_START = 1e-2

#: ... and once the plain iteration contracts steadily: each of the last
#: :data:`ANDERSON_SETTLE` ratios of consecutive updates below 1, and within
#: :data:`ANDERSON_STEADY` of each other. A dip of the update below ANDERSON_START while an
#: interface cell is still on its way (the update grows again afterwards) is not that
#: regime: mixed from there, the sample pair fig6d at the defaults converged to a fixed
#: point the plain iteration leaves (0.47 from the plain steady state).
ANDERSON_SETTLE = 3
ANDERSON_STEADY = 0.1

#: Steps without a new smallest residual after which Anderson mixing gives up on a gap
#: and the plain iteration (with the paper's test) finishes it.
ANDERSON_PATIENCE = 30

#: What the slice planes hold: the paper's hard +1/-1 phases, or the slices' own signed
#: distance mapped to the interface profile.
SLICE_PROFILES = ("hard", "sdf")

#: Cells transformed per scipy.fft call in the structured step (a 256x256 plane).
_CHUNK_CELLS = 2**16

#: float32 solves stop when ||phi^{n+1} - phi^n||_inf falls below this: 32 float32 epsilons.
FLOAT32_FLOOR = 32 * float(np.finfo(np.float32).eps)


#: ``(s, stretch)``: how much wider than ``W`` cells the equilibrium interface of order
#: ``s`` is at ``eps = (W h / (2 sqrt 2 atanh 0.9))^s``, relative to ``s = 1``: measured
#: by tools/calibrate_interface.py (a relaxed flat interface, W = 4, its -0.9..0.9 width).
INTERFACE_STRETCH = (
    (0.20, 20.3189),
    (0.25, 8.1263),
    (0.30, 4.6838),
    (0.35, 3.2406),
    (0.40, 2.4485),
    (0.45, 1.9942),
    (0.50, 1.6864),
    (0.55, 1.5109),
    (0.60, 1.3810),
    (0.65, 1.2611),
    (0.70, 1.1552),
    (0.75, 1.1196),
    (0.80, 1.0888),
    (0.85, 1.0620),
    (0.90, 1.0386),
    (0.95, 1.0181),
    (1.00, 1.0000),
)


def interface_eps(width: float, s: float, cell: float = PAPER_CELL) -> float:
    """The ``eps`` whose equilibrium interface of order ``s`` is ``width`` cells wide.

    ``eps = (width h / (2 sqrt 2 atanh 0.9 k_s))^s`` with ``k_s`` the measured stretch of
    :data:`INTERFACE_STRETCH` (interpolated in log): at ``s = 1`` and 4 cells it is
    :func:`paper_eps`, and at every other s the interface comes out as wide as the s = 1
    one of the same ``width`` (the -0.9..0.9 distance). Calibrated for ``s >= 0.2``.

    Raises
    ------
    ParameterError
        ``width`` not positive, or ``s`` outside the calibrated range.
    """
    orders = [row[0] for row in INTERFACE_STRETCH]
    if not (math.isfinite(width) and width > 0):
        raise ParameterError(f"interface must be a width > 0 in cells, got {width!r}")
    if not orders[0] <= s <= 1:
        raise ParameterError(
            f"interface is calibrated for {orders[0]:g} <= s <= 1, got s = {s}; give eps instead"
        )
    stretch = math.exp(np.interp(s, orders, [math.log(row[1]) for row in INTERFACE_STRETCH]))
    return (width * cell / (2.0 * math.sqrt(2.0) * math.atanh(0.9) * stretch)) ** s


def paper_eps(cell: float = PAPER_CELL) -> float:
    """The paper's interface parameter ``eps = 4h / (2 sqrt(2) atanh(0.9))``.

    With this ``eps`` the tanh profile of the classic equation goes from -0.9 to 0.9
    over four cells.
    """
    return 4.0 * cell / (2.0 * math.sqrt(2.0) * math.atanh(0.9))


def box_planes(nh: int) -> int:
    """Default z size of the periodic box for a gap of ``nh`` steps.

    The smallest box with a dummy plane on each side of the slab (``nh + 3`` planes),
    rounded up to a size scipy.fft transforms fast. docs/box-study.md and
    docs/accuracy.md hold the measurements behind it: the less dummy space, the closer
    the reconstruction stays to the slices and the cheaper each step.
    """
    return scipy.fft.next_fast_len(nh + 3, real=True)


@dataclass(frozen=True)
class SolverParameters:
    """Parameters of one gap solve, defaults from Section 4 of the paper.

    Parameters
    ----------
    s : float
        Fractional order, ``0 < s <= 1``; ``s = 1`` is the classic Cahn–Hilliard equation.
        The paper fixes no default; 0.5 is the measured choice (docs/accuracy.md): at
        ``s = 1`` the flow cuts shapes only a few cells across.
    eps : float or None
        Interface parameter in units of the box (the paper's unit square is 64 cells);
        None gives :func:`interface_eps` of ``interface`` when that is set, else
        :func:`paper_eps` of ``cell``.
    dt : float
        Time step, ``> 0``.
    alpha : float
        Weight of the slice data in the slice-plane reset, ``0 <= alpha <= 1``.
    nh : int
        Grid steps between the two slices (``nh - 1`` solved planes), ``>= 2``.
    nz : int or None
        Planes in the periodic z box, slab plus dummy space, ``>= nh + 3``. None gives
        :func:`box_planes` of ``nh``; 64 is the paper's box.
    tol : float
        Tolerance of the paper's stopping test, ``>= 0`` (float64 solves; float32 solves
        stop at the rounding floor :data:`FLOAT32_FLOOR` instead).
    max_iter : int
        Iteration cap, ``>= 0``; 0 returns the start (what the flow adds is measured
        against it).
    flow_time : float or None
        Time the flow runs from the start, ``> 0`` (``ceil(flow_time / dt)`` steps of
        the plain iteration), then stops (``stopped_by='flow_time'``); None runs it to
        the steady state by the stopping test (the paper). Anderson mixing always runs
        to its residual test. fracrecon's command uses 1.0: on real anatomy the steady
        state moves the start's folded surfaces off the truth (docs/method.md).
    cell : float
        Side of a grid cell in box units, ``> 0``; the paper's ``1/64``.
    dtype : {'float64', 'float32'}
        Floating point type of the solve.
    init : {'linear', 'sdf', 'aligned', 'parts'}
        Start of the iteration, a row of :data:`fracrecon.start.STARTS`: the paper's
        linear blend of the two +1/-1 phases, or the linear blend of the two slices'
        signed distance maps (in cells) mapped to the equilibrium profile
        ``tanh(d h / (sqrt(2) eps))`` of the interface, that blend carried along the
        shift that lays one slice onto the other, or each connected part carried along
        its own (:func:`initial_phase`).
    interface : float or None
        Width in cells of the equilibrium interface at order ``s``; when set it decides
        ``eps`` (:func:`interface_eps`, recomputed for every ``s``). None: ``eps`` as
        given, or the paper's, whose interface is 4 cells at s = 1 but a fraction of a
        cell at s = 0.5.
    iteration : {'plain', 'anderson'}
        ``'plain'``: the paper's iteration, each step the splitting step then the slice
        reset, stopped by the paper's test. ``'anderson'``: Anderson mixing of that same
        map over the last ``depth`` steps (:class:`AndersonMixer`), stopped when the
        residual ``||G(phi) - phi||_inf`` falls below ``residual_tol``.
    depth : int
        Anderson's mixing depth m, ``>= 1``.
    residual_tol : float
        Anderson's stopping tolerance on the residual, ``> 0``.
    slice_profile : {'hard', 'sdf'}
        What the two slice planes hold, as data and start: the paper's +1/-1 phases of
        the masks, or each mask's own signed distance mapped to the same profile
        (:func:`slice_phase`), so the field is smooth across the slice planes while its
        zero level still runs through the slices' contours.
    ends : {'flow', 'start'}
        A gap where the shape ends (one slice empty or full, the other not): ``'flow'``
        solves it like any other (the paper); ``'start'`` keeps its start, whose cap is
        the signed-distance dome of :data:`START_END_DEPTH` (the flow there grows a cap
        towards the empty slice, which at 2 mm gaps costs surface accuracy:
        docs/surface-study.md).
    start_slices : {2, 4}
        Slices the ``'sdf'`` and ``'aligned'`` starts interpolate through in z: the gap's
        two (a line), or those and the slices beyond them (a cubic limited to the two
        slices' range, :func:`~fracrecon.start.limited_cubic_blend`). The first and
        last gap of a stack, and a gap next to an empty slice, use the two.
    """

    s: float = 0.5
    eps: float | None = None
    dt: float = 0.1
    alpha: float = 0.5
    nh: int = 10
    nz: int | None = None
    tol: float = 1e-12
    max_iter: int = 20000
    cell: float = PAPER_CELL
    dtype: str = "float64"
    init: str = "linear"
    slice_profile: str = "hard"
    interface: float | None = None
    iteration: str = "plain"
    depth: int = 5
    residual_tol: float = 1e-10
    ends: str = "flow"
    start_slices: int = 2
    flow_time: float | None = None

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, rule: str, value: object) -> None:
            if not ok:
                raise ParameterError(f"{name} must be {rule}, got {value!r}")

        def finite(v: object) -> bool:
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

        need(finite(self.s) and 0 < self.s <= 1, "s", "in (0, 1]", self.s)
        need(finite(self.dt) and self.dt > 0, "dt", "> 0", self.dt)
        need(finite(self.alpha) and 0 <= self.alpha <= 1, "alpha", "in [0, 1]", self.alpha)
        need(finite(self.cell) and self.cell > 0, "cell", "> 0", self.cell)
        need(isinstance(self.nh, int) and self.nh >= 2, "nh", "an integer >= 2", self.nh)
        need(finite(self.tol) and self.tol >= 0, "tol", ">= 0", self.tol)
        need(
            isinstance(self.max_iter, int) and self.max_iter >= 0,
            "max_iter",
            "an integer >= 0",
            self.max_iter,
        )
        need(self.dtype in ("float64", "float32"), "dtype", "'float64' or 'float32'", self.dtype)
        need(self.init in INITS, "init", " or ".join(repr(i) for i in INITS), self.init)
        need(
            self.iteration in ITERATIONS,
            "iteration",
            " or ".join(repr(i) for i in ITERATIONS),
            self.iteration,
        )
        need(
            isinstance(self.depth, int) and self.depth >= 1, "depth", "an integer >= 1", self.depth
        )
        need(
            finite(self.residual_tol) and self.residual_tol > 0,
            "residual_tol",
            "> 0",
            self.residual_tol,
        )
        need(
            self.slice_profile in SLICE_PROFILES,
            "slice_profile",
            " or ".join(repr(p) for p in SLICE_PROFILES),
            self.slice_profile,
        )
        need(self.ends in ENDS, "ends", " or ".join(repr(e) for e in ENDS), self.ends)
        need(self.start_slices in START_SLICES, "start_slices", "2 or 4", self.start_slices)
        need(
            self.flow_time is None or (finite(self.flow_time) and self.flow_time > 0),
            "flow_time",
            "> 0 (or None: the steady state)",
            self.flow_time,
        )
        if self.interface is not None:  # it decides eps, also in a replace() with another s
            object.__setattr__(self, "eps", interface_eps(self.interface, self.s, self.cell))
        if self.eps is None:
            object.__setattr__(self, "eps", paper_eps(self.cell))
        need(finite(self.eps) and self.eps > 0, "eps", "> 0", self.eps)
        if self.nz is None:
            object.__setattr__(self, "nz", box_planes(self.nh))
        need(
            isinstance(self.nz, int) and self.nz >= self.nh + 3,
            "nz",
            f"an integer >= nh + 3 = {self.nh + 3} (slab of nh + 1 planes and a dummy plane "
            "on each side)",
            self.nz,
        )

    def to_dict(self) -> dict:
        """Plain dict, for reports."""
        return asdict(self)


@dataclass(frozen=True)
class GapReport:
    """What one gap solve did.

    Attributes
    ----------
    iterations : int
        Steps taken.
    stopped_by : {'tol', 'floor', 'residual', 'flow_time', 'max_iter', 'start', 'constant', \
'direct'}
        Which test ended the loop: the paper's tolerance test, the float32 rounding floor
        (:data:`FLOAT32_FLOOR`, float32 solves only), Anderson's residual test, the end
        of ``flow_time`` (a short flow, by choice) or the iteration cap;
        ``'start'`` for ``max_iter = 0`` (the start, no step: not a convergence);
        ``'constant'`` for a gap between two equal constant slices (nothing to solve),
        ``'direct'`` for a non-iterative baseline method.
    final_update : float
        ``||phi^{n+1} - phi^n||_inf`` of the last step.
    final_update_change : float
        The quantity the paper's test compares with ``tol`` at the last step.
    wall_time : float
        Seconds spent in the solve.
    box_shape : tuple of int
        ``(nz, ny, nx)`` of the periodic box.
    min_cross_section : int
        Fewest inside cells (phi > 0) on any plane of the slab: 0 means the
        reconstruction is cut somewhere between the slices.
    """

    iterations: int
    stopped_by: str
    final_update: float
    final_update_change: float
    wall_time: float
    box_shape: tuple[int, int, int]
    min_cross_section: int

    @property
    def converged(self) -> bool:
        return self.stopped_by != "max_iter"

    def to_dict(self) -> dict:
        d = asdict(self)
        d["box_shape"] = list(self.box_shape)
        d["converged"] = self.converged
        return d


@dataclass(frozen=True)
class GapSolution:
    """Phase field of one gap.

    Attributes
    ----------
    phase : (nh + 1, Y, X) ndarray
        Planes from the bottom slice (index 0) to the top slice (index nh), as the
        solver left them (slice planes after the weighted-average reset).
    report : GapReport
    start_distance : (nh - 1, Y, X) float16 ndarray or None
        With ``keep_start``: :func:`start_distance` of the start on the gap's inner
        planes (what ``--mesh-field anchored`` holds the flow to); None otherwise.
    """

    phase: np.ndarray
    report: GapReport = field(repr=False)
    start_distance: np.ndarray | None = field(default=None, repr=False)


def wavenumbers_squared(shape: tuple[int, ...], cell: float, dtype=np.float64) -> np.ndarray:
    """``K2 = sum (2 pi p_i / L_i)^2`` on the ``rfftn`` layout of a grid of ``shape``.

    ``L_i = shape[i] * cell``; the last axis is the half spectrum of a real transform.
    """
    k2 = np.zeros([*shape[:-1], shape[-1] // 2 + 1], dtype=dtype)
    ndim = len(shape)
    for axis, n in enumerate(shape):
        if axis == ndim - 1:
            k = 2.0 * np.pi * scipy.fft.rfftfreq(n, d=cell)
        else:
            k = 2.0 * np.pi * scipy.fft.fftfreq(n, d=cell)
        view = [1] * ndim
        view[axis] = k.size
        k2 += (k.astype(dtype) ** 2).reshape(view)
    return k2


def fractional_laplacian(phi: np.ndarray, s: float, cell: float) -> np.ndarray:
    """Spectral ``(-Lap)^s phi`` on the periodic box, symbol ``K2^s``."""
    phi = np.asarray(phi)
    k2 = wavenumbers_squared(phi.shape, cell, dtype=np.float64)
    return scipy.fft.irfftn(k2**s * scipy.fft.rfftn(phi), s=phi.shape, axes=range(phi.ndim))


def free_energy(phi: np.ndarray, params: SolverParameters) -> float:
    """Discrete Ginzburg–Landau energy per unit volume on the periodic box.

    ``mean(F(phi)) + eps^2/2 * mean(phi (-Lap)^s phi)``, ``F = (phi^2 - 1)^2 / 4``.
    """
    phi = np.asarray(phi, dtype=np.float64)
    k2 = wavenumbers_squared(phi.shape, params.cell)
    phi_hat = scipy.fft.rfftn(phi)
    weight = np.full(k2.shape, 2.0)  # half spectrum: count conjugate pairs twice
    weight[..., 0] = 1.0
    if phi.shape[-1] % 2 == 0:
        weight[..., -1] = 1.0
    gradient = float(np.sum(weight * k2**params.s * np.abs(phi_hat) ** 2)) / phi.size**2
    bulk = float(np.mean((phi**2 - 1.0) ** 2 / 4.0))
    return bulk + 0.5 * params.eps**2 * gradient


class SpectralCH:
    """Symbols of the scheme for one box shape, computed once; :meth:`step` advances.

    Parameters
    ----------
    shape : (nz, ny, nx) tuple of int
    params : SolverParameters
    workers : int or None
        Threads for scipy.fft (None: scipy's default, -1: all cores).
    """

    def __init__(
        self, shape: tuple[int, int, int], params: SolverParameters, *, workers: int | None = None
    ) -> None:
        self.shape = tuple(int(n) for n in shape)
        self.params = params
        self.workers = workers
        self.dtype = np.dtype(params.dtype)
        k2 = wavenumbers_squared(self.shape, params.cell, dtype=np.float64)
        # denom = 1 + dt K2 (2 + eps^2 K2^s), in place: two float64 half-spectra at most
        denom = k2**params.s
        denom *= params.eps**2
        denom += 2.0
        denom *= k2
        denom *= params.dt
        denom += 1.0
        np.divide(1.0, denom, out=denom)
        k2 *= -params.dt
        k2 *= denom
        # hat(phi^{n+1}) = keep * hat(phi^n) + push * hat(phi^3 - 3 phi)
        self.keep = denom.astype(self.dtype)  # 1 / denom
        self.push = k2.astype(self.dtype)  # -dt K2 / denom
        shape_half = k2.shape
        del k2, denom
        self._nonlinear: np.ndarray | None = None  # the plain step's, made on first use
        # buffers of the structured step, reused by every step: a fresh box-sized array
        # per transform costs page faults that are a sixth of a 512x512 step
        spectrum_dtype = np.result_type(self.dtype, np.complex64)
        self._phi_hat = np.empty(shape_half, dtype=spectrum_dtype)
        self._nl_hat = np.empty(shape_half, dtype=spectrum_dtype)
        # planes transformed per call: one for big planes (cache-sized work, no box-sized
        # temporaries), the whole slab for small ones (the per-call cost dominates there)
        self._chunk = max(1, _CHUNK_CELLS // (self.shape[1] * self.shape[2]))
        self._planes = np.empty((min(self._chunk, self.shape[0]), *self.shape[1:]), self.dtype)

    def step(
        self,
        phi: np.ndarray,
        *,
        slab: tuple[int, int] | None = None,
        out: np.ndarray | None = None,
        slab_spectra: np.ndarray | None = None,
    ) -> np.ndarray:
        """One step of the scheme on the periodic box.

        Without ``slab`` it is the plain step on the whole box and returns a new array.

        ``slab=(kb, kt)`` says every plane below ``kb`` equals plane ``kb`` and every
        plane above ``kt`` equals plane ``kt`` (the dummy space), and that the caller
        overwrites the slice planes and the dummy space after the step (the slice
        reset). The step then uses that structure: the in-plane FFTs of phi and of the
        cubic term are done on the slab only, a few planes per call (one plane when the
        planes are 256x256 or more: its cubic term is formed just before its transform,
        while the plane is in cache), and copied to the dummy planes before the z
        transform; the inverse transform fills only the planes the reset reads
        (``kb + 1 .. kt - 1``, and ``kb`` when ``nh = 2``). The result is written to
        ``out`` (a new array if None; it must not be ``phi``), whose other planes are
        left as they were. The spectra live in buffers kept by this object, so no
        box-sized array is allocated per step.

        ``slab_spectra``, with ``slab``: the in-plane spectra (``rfft2``) of the slab's
        ``nh + 1`` planes of ``phi``, known already (carried from the last step by
        :func:`solve_gap`): they are used instead of transforming ``phi`` again, which
        saves a third of the step's transforms. After a structured step,
        :attr:`spectra` holds the in-plane spectra of the step's result on every plane.
        """
        if slab is None:
            if self._nonlinear is None:
                self._nonlinear = np.empty(self.shape, dtype=self.dtype)
            nl = self._nonlinear
            np.multiply(phi, phi, out=nl)
            nl -= 3.0
            nl *= phi  # phi^3 - 3 phi
            phi_hat = scipy.fft.rfftn(phi, workers=self.workers)
            nl_hat = scipy.fft.rfftn(nl, workers=self.workers, overwrite_x=True)
            phi_hat *= self.keep
            nl_hat *= self.push
            phi_hat += nl_hat
            return scipy.fft.irfftn(phi_hat, s=self.shape, workers=self.workers, overwrite_x=True)
        kb, kt = slab
        if out is None:
            out = np.empty(self.shape, dtype=self.dtype)
        elif out is phi or out.shape != self.shape:
            raise ParameterError(f"out must be a separate array of shape {self.shape}")
        phi_hat, nl_hat = self._phi_hat, self._nl_hat
        workers, chunk = self.workers, self._chunk
        if slab_spectra is not None:
            phi_hat[kb : kt + 1] = slab_spectra
        for k in range(kb, kt + 1, chunk):
            end = min(k + chunk, kt + 1)
            src, cubic = phi[k:end], self._planes[: end - k]
            if slab_spectra is None:
                phi_hat[k:end] = scipy.fft.rfft2(src, workers=workers)
            np.multiply(src, src, out=cubic)
            np.subtract(cubic, 3.0, out=cubic)
            np.multiply(cubic, src, out=cubic)  # phi^3 - 3 phi
            nl_hat[k:end] = scipy.fft.rfft2(cubic, workers=workers, overwrite_x=True)
        for spectrum in (phi_hat, nl_hat):
            spectrum[:kb] = spectrum[kb]
            spectrum[kt + 1 :] = spectrum[kt]
            # in place: a contiguous complex array with overwrite_x
            _inplace(scipy.fft.fft(spectrum, axis=0, workers=workers, overwrite_x=True), spectrum)
        np.multiply(phi_hat, self.keep, out=phi_hat)
        np.multiply(nl_hat, self.push, out=nl_hat)
        np.add(phi_hat, nl_hat, out=phi_hat)
        _inplace(scipy.fft.ifft(phi_hat, axis=0, workers=workers, overwrite_x=True), phi_hat)
        # inverse: the in-plane inverse of the planes the reset reads
        lo = kb if kt - kb == 2 else kb + 1
        shape2 = self.shape[1:]
        for k in range(lo, kt, chunk):
            end = min(k + chunk, kt)
            out[k:end] = scipy.fft.irfft2(phi_hat[k:end], s=shape2, workers=workers)
        return out

    @property
    def spectra(self) -> np.ndarray:
        """``(nz, Y, X // 2 + 1)``: after a structured :meth:`step`, the in-plane spectra
        of its result on every plane (before the slice reset); overwritten by the next."""
        return self._phi_hat


def _inplace(result: np.ndarray, buffer: np.ndarray) -> None:
    """Copy an FFT result into its buffer unless scipy already wrote it there.

    scipy.fft transforms a contiguous complex array in place with ``overwrite_x`` and
    returns a view of it; the copy is the fallback for a scipy that does not.
    """
    same = (
        result.ctypes.data == buffer.ctypes.data
        and result.shape == buffer.shape
        and result.strides == buffer.strides
    )
    if not same:
        buffer[...] = result


def slice_phase(mask: np.ndarray, params: SolverParameters) -> np.ndarray:
    """The phase a slice plane holds: ``params.slice_profile`` of a (Y, X) mask.

    ``'hard'``: +1 inside, -1 outside. ``'sdf'``: ``tanh(d h / (sqrt(2) eps))`` of the
    mask's signed distance ``d`` in cells (:func:`fracrecon.start.signed_distance`,
    zero halfway between boundary pixels): the equilibrium profile of the interface, with
    its zero level on the slice's contour. An empty or a full mask is -1 or +1.
    """
    mask = np.asarray(mask, dtype=bool)
    if params.slice_profile == "hard" or not mask.any() or mask.all():
        return np.where(mask, 1.0, -1.0)
    return np.tanh(signed_distance(mask) * params.cell / (math.sqrt(2.0) * params.eps))


def initial_phase(
    bottom: np.ndarray,
    top: np.ndarray,
    nh: int,
    params: SolverParameters | None = None,
    outer: tuple | None = None,
    gap: float | None = None,
) -> np.ndarray:
    """Start of the iteration over the gap, ``(nh + 1, Y, X)``.

    The row ``params.init`` of :data:`fracrecon.start.STARTS` (None: the paper's
    ``'linear'``). ``init='linear'`` (the paper): ``(1 - theta) bottom + theta top``.
    ``init='sdf'``: the same blend of the slices' signed distances ``d`` (in cells),
    mapped to the interface profile ``tanh(d h / (sqrt(2) eps))``. ``init='aligned'``:
    that blend carried along the shift that lays one slice onto the other
    (:func:`fracrecon.start.aligned_blend`). ``outer``: ``(below, above, t_below,
    t_above)``, the masks beyond the gap and their positions in gap lengths, for the
    four-slice start (``params.start_slices == 4``; ignored otherwise). ``init='parts'``:
    each connected part carried along its own shift (:func:`fracrecon.parts.part_blend`;
    ``gap``, the gap's length in pixels, sets its search radius; with four start slices
    a part that does not move takes the four-slice cubic).
    """
    params = params or SolverParameters()
    return STARTS[params.init](
        bottom,
        top,
        nh,
        cell=params.cell,
        eps=params.eps,  # type: ignore[arg-type]
        outer=outer if params.start_slices == 4 else None,
        gap=gap,
    )


def start_distance(start: np.ndarray, params: SolverParameters) -> np.ndarray:
    """The signed distance in pixels (float64, > 0 inside) of a start's interface
    profile ``tanh(d h / (sqrt(2) eps))`` (:func:`initial_phase`): ``d`` back, with a
    saturated +-1 taken as ``1 - 1e-12``."""
    scale = math.sqrt(2.0) * float(params.eps) / params.cell  # profile -> pixels
    return scale * np.arctanh(np.clip(start, -1 + 1e-12, 1 - 1e-12))


def _start_box(shape, dtype, slab: tuple[int, int], inputs: tuple, keep: bool) -> tuple:
    """``(phi, kept)``: the solve's box with the start (:func:`initial_phase` of
    ``inputs``, ``(bottom, top, params, outer, gap)``) on the slab ``(kb, kt)`` and
    copies of its end planes beyond, and with ``keep`` the start's
    :func:`kept_start_distance` on the inner planes (else None)."""
    bottom, top, params, outer, gap = inputs
    kb, kt = slab
    start = initial_phase(bottom, top, kt - kb, params, outer, gap)
    kept = kept_start_distance(start[1:-1], params) if keep else None
    phi = np.empty(shape, dtype=dtype)
    phi[kb : kt + 1] = start
    del start
    phi[:kb] = phi[kb]
    phi[kt + 1 :] = phi[kt]
    return phi, kept


def kept_start_distance(start: np.ndarray, params: SolverParameters) -> np.ndarray:
    """:func:`start_distance` as a solve keeps it (``keep_start``): float16, a distance
    too small for it keeping its sign (the smallest subnormal), so a voxel on the
    start's surface stays on its side."""
    distance = start_distance(start, params)
    out = distance.astype(np.float16)
    tiny = (out == 0) & (distance != 0)
    out[tiny] = np.copysign(np.finfo(np.float16).smallest_subnormal, distance[tiny])
    return out


#: The arrays :func:`solve_gap` holds at its peak, by kind (calibrated with tracemalloc:
#: 5.1-6.1 boxes plus a slab measured at 96x96..512x512, nz 15..128, this count 0.97-1.06
#: of it). Real ``(nz, Y, X)`` boxes in the solve dtype: ``phi``, the array the step
#: writes into, and the two real symbols (``keep``, ``push``: half a box each).
SOLVE_BOXES = 3
#: Complex ``(nz, Y, X // 2 + 1)`` half spectra in the solve dtype: hat phi and hat of
#: the nonlinear term, reused by every step.
SOLVE_HALF_SPECTRA = 2
#: float64 ``(nh + 1, Y, X)`` slabs: the start and the returned phase.
SOLVE_SLABS = 2
#: Complex ``(nh + 1, Y, X // 2 + 1)`` half spectra of the slab in the solve dtype: the
#: spectra carried from step to step (:class:`_CarriedSpectra`).
SOLVE_SLAB_SPECTRA = 1


def solve_memory(plane_shape: tuple[int, int], params: SolverParameters) -> int:
    """Bytes the arrays of one :func:`solve_gap` on planes of ``plane_shape`` take at the peak.

    Parameters
    ----------
    plane_shape : (Y, X) tuple of int
        In-plane size of the gap's box.
    params : SolverParameters
        ``nz``, ``nh`` and ``dtype`` set the box and the item size.

    Returns
    -------
    int
        :data:`SOLVE_BOXES` boxes and :data:`SOLVE_HALF_SPECTRA` half spectra of the
        ``(nz, Y, X)`` box in the solve dtype, plus :data:`SOLVE_SLABS` float64 slabs
        and :data:`SOLVE_SLAB_SPECTRA` half spectra of the slab; with Anderson mixing
        also its ``2 depth + 2`` slabs in the solve dtype.
    """
    y, x = (int(n) for n in plane_shape)
    item = np.dtype(params.dtype).itemsize
    nz = int(params.nz)  # type: ignore[arg-type]
    box = nz * y * x * item
    half_spectrum = nz * y * (x // 2 + 1) * 2 * item
    slab = (params.nh + 1) * y * x * 8
    slab_spectrum = (params.nh + 1) * y * (x // 2 + 1) * 2 * item
    mixing = 0
    if params.iteration == "anderson":  # depth residual and value differences, and the last pair
        mixing = (2 * params.depth + 2) * (params.nh + 1) * y * x * item
    return (
        SOLVE_BOXES * box
        + SOLVE_HALF_SPECTRA * half_spectrum
        + SOLVE_SLABS * slab
        + SOLVE_SLAB_SPECTRA * slab_spectrum
        + mixing
    )


class AndersonMixer:
    """Anderson acceleration of a fixed-point map ``x <- G(x)`` on arrays of one shape.

    Keeps the last ``depth`` differences of the residuals ``r = G(x) - x`` and of the
    map's values ``g = G(x)``, and mixes them: ``x_new = g - dG gamma`` with ``gamma`` the
    least-squares fit ``min ||r - dR gamma||_2``. The small Gram matrix ``dR^T dR`` is
    updated one column per step (``depth`` dot products), so a step costs about
    ``3 depth`` passes over the arrays next to the map's transforms. The history is
    cleared (a restart) when the residual grows by more than ``restart``, and the mixed
    iterate is kept within ``[-bound, bound]``. Deterministic: the same inputs give the
    same iterates bit for bit.
    """

    def __init__(
        self, shape: tuple[int, ...], dtype, depth: int, *, restart: float = 2.0, bound: float = 2.0
    ) -> None:
        self.depth = depth
        self.restart = restart
        self.bound = bound
        self._dr = np.zeros((depth, *shape), dtype=dtype)
        self._dg = np.zeros((depth, *shape), dtype=dtype)
        self._gram = np.zeros((depth, depth))
        self._r_prev = np.empty(shape, dtype=dtype)
        self._g_prev = np.empty(shape, dtype=dtype)
        self._count = 0  # columns held
        self._next = 0  # slot the next column goes to
        self._have_prev = False
        self._norm_prev = math.inf
        self.restarts = 0

    def clear(self) -> None:
        self._count = self._next = 0
        self._have_prev = False
        self._norm_prev = math.inf

    def mix(self, g: np.ndarray, r: np.ndarray) -> None:
        """Replace ``g = G(x)`` by the mixed next iterate, given ``r = G(x) - x``."""
        norm = float(np.sqrt(np.vdot(r, r).real))
        if self._have_prev and norm > self.restart * self._norm_prev:
            self.clear()
            self.restarts += 1
        if self._have_prev:
            k = self._next
            np.subtract(r, self._r_prev, out=self._dr[k])
            np.subtract(g, self._g_prev, out=self._dg[k])
            self._count = min(self._count + 1, self.depth)
            self._next = (k + 1) % self.depth
            for j in range(self._count):
                self._gram[k, j] = self._gram[j, k] = float(np.vdot(self._dr[k], self._dr[j]).real)
        np.copyto(self._r_prev, r)
        np.copyto(self._g_prev, g)
        self._have_prev = True
        self._norm_prev = norm
        m = self._count
        if m == 0:
            return
        gram = self._gram[:m, :m]
        rhs = np.array([float(np.vdot(self._dr[j], r).real) for j in range(m)])
        scale = max(float(np.trace(gram)) / m, 1e-300)
        try:
            gamma = np.linalg.solve(gram + 1e-10 * scale * np.eye(m), rhs)
        except np.linalg.LinAlgError:
            self.clear()
            return
        for j in range(m):
            g -= gamma[j] * self._dg[j]
        np.clip(g, -self.bound, self.bound, out=g)


def _is_end(bottom: np.ndarray, top: np.ndarray) -> bool:
    """Whether the shape ends in this gap: one slice all inside or all outside, the other
    not (both uniform is a constant gap)."""
    uniform = [bool(np.all(p > 0) or np.all(p <= 0)) for p in (bottom, top)]
    return uniform[0] != uniform[1]


def _check_slice_pair(bottom: np.ndarray, top: np.ndarray) -> None:
    if bottom.ndim != 2 or bottom.shape != top.shape:
        raise ParameterError(
            f"the two slices must be 2D arrays of one shape, got {bottom.shape} and {top.shape}"
        )
    if min(bottom.shape) < 2:
        raise ParameterError(f"slices must be at least 2x2 pixels, got {bottom.shape}")
    for name, a in (("bottom", bottom), ("top", top)):
        if not np.all(np.isfinite(a)):
            raise ParameterError(f"the {name} slice phase holds NaN or inf values")


def solve_gap(
    bottom: np.ndarray,
    top: np.ndarray,
    params: SolverParameters | None = None,
    *,
    workers: int | None = None,
    progress: Callable[[int, float], None] | None = None,
    progress_every: int = 50,
    outer: tuple | None = None,
    gap: float | None = None,
    keep_start: bool = False,
) -> GapSolution:
    """Reconstruct the gap between two slice phases.

    Parameters
    ----------
    bottom, top : (Y, X) ndarray
        Phases of the lower and upper slice, +1 inside and -1 outside (values between
        are allowed).
    params : SolverParameters, optional
    workers : int, optional
        Threads for scipy.fft; None: 1 for boxes under 2**20 cells, every core above.
    progress : callable, optional
        Called as ``progress(iteration, update)`` every ``progress_every`` steps and at
        the end; it must not raise.
    outer, gap : optional
        For the start (:func:`initial_phase`).
    keep_start : bool
        Also return the start's :func:`kept_start_distance` on the inner planes
        (``GapSolution.start_distance``, for the anchored mesh field).

    Returns
    -------
    GapSolution
        The slab of ``nh + 1`` planes and the report.
    """
    params = params or SolverParameters()
    bottom = np.asarray(bottom, dtype=np.float64)
    top = np.asarray(top, dtype=np.float64)
    _check_slice_pair(bottom, top)
    started = time.perf_counter()
    if params.ends == "start" and _is_end(bottom, top):
        params = replace(params, max_iter=0)
    if params.slice_profile != "hard":  # the slices' own profile, from their masks
        bottom, top = slice_phase(bottom > 0, params), slice_phase(top > 0, params)
    dtype = np.dtype(params.dtype)
    nh, nz = params.nh, int(params.nz)  # type: ignore[arg-type]
    kb = (nz - (nh + 1)) // 2
    kt = kb + nh
    shape = (nz, *bottom.shape)
    if workers is None:
        workers = 1 if math.prod(shape) < 2**20 else -1
    ch = SpectralCH(shape, params, workers=workers)  # type: ignore[arg-type]
    phi, kept = _start_box(shape, dtype, (kb, kt), (bottom, top, params, outer, gap), keep_start)
    data_bottom = (params.alpha * bottom).astype(dtype)
    data_top = (params.alpha * top).astype(dtype)
    beta = dtype.type(1.0 - params.alpha)
    # the dummy planes copy the slice planes, so the update's max over the slab is its max
    # over the box: measure it on the slab only
    diff = np.empty((nh + 1, *bottom.shape), dtype=dtype)

    stopping = _stopping_rule(params, dtype, diff.shape)
    carry = _CarriedSpectra(nh, data_bottom, data_top, beta)
    update = math.nan
    stopped_by = "max_iter" if params.max_iter else "start"
    flow_steps = _flow_steps(params)
    iterations = 0
    spare = np.empty_like(phi)  # the step writes into it; the two arrays swap every step
    for n in range(1, params.max_iter + 1):
        new = ch.step(phi, slab=(kb, kt), out=spare, slab_spectra=carry.spectra)
        # slice planes: weighted average of the data and the linear extrapolation
        new[kt] = beta * (2.0 * new[kt - 1] - new[kt - 2]) + data_top
        new[kb] = beta * (2.0 * new[kb + 1] - new[kb + 2]) + data_bottom
        # dummy space: copies of the slice planes. The structured step reads only the
        # slab and transforms as if the planes beyond it repeated the slice planes, so the
        # copies are implied and not written.
        np.subtract(new[kb : kt + 1], phi[kb : kt + 1], out=diff)
        update = float(max(diff.max(), -diff.min()))
        iterations = n
        stop = stopping(n, update, new[kb : kt + 1], diff)
        if stopping.mixed:  # new changed outside the step: transform it next time
            carry.spectra = None
        else:
            carry.reset(ch.spectra[kb : kt + 1])
        phi, spare = new, phi
        if stop is None and n == flow_steps:
            stop = "flow_time"
        if stop is not None:
            stopped_by = stop
            break
        if progress is not None and n % progress_every == 0:
            progress(n, update)
    if progress is not None:
        progress(iterations, update)

    slab = np.ascontiguousarray(phi[kb : kt + 1], dtype=np.float64)
    seconds = time.perf_counter() - started
    change = stopping.change
    report = GapReport(iterations, stopped_by, update, change, seconds, shape, _thinnest(slab))
    return GapSolution(phase=slab, report=report, start_distance=kept)


def _flow_steps(params: SolverParameters) -> int | None:
    """Steps of the plain iteration that make up ``params.flow_time`` (None: no limit)."""
    if params.flow_time is None or params.iteration != "plain":
        return None
    return max(1, math.ceil(params.flow_time / params.dt - 1e-9))


class _CarriedSpectra:
    """The in-plane spectra of the slab's planes from one step to the next.

    The step leaves the spectra of its result (:attr:`SpectralCH.spectra`), and the slice
    reset is linear, so the spectra of the next iterate are those spectra with the reset
    done on them too (the data planes' spectra computed once): the step need not
    transform ``phi`` again. :attr:`spectra` is None before the first step and after
    ``phi`` changed outside the step (Anderson mixing): the step transforms it then.
    """

    def __init__(self, nh: int, data_bottom: np.ndarray, data_top: np.ndarray, beta) -> None:
        self.nh, self.beta = nh, beta
        self.data_bottom = scipy.fft.rfft2(data_bottom)
        self.data_top = scipy.fft.rfft2(data_top)
        self._buffer = np.empty((nh + 1, *self.data_top.shape), dtype=self.data_top.dtype)
        self.spectra: np.ndarray | None = None

    def reset(self, result: np.ndarray) -> None:
        """The spectra of the new iterate from those of the step's ``result`` on the slab
        (``nh + 1`` planes, before the reset), as the reset makes it in real space."""
        nh, beta, ours = self.nh, self.beta, self._buffer
        ours[1:nh] = result[1:nh]
        np.multiply(result[nh - 1], 2.0, out=ours[nh])
        ours[nh] -= result[nh - 2]
        ours[nh] *= beta
        ours[nh] += self.data_top
        # as in real space, the bottom reads the top plane after its reset when nh == 2
        np.multiply(ours[1], 2.0, out=ours[0])
        ours[0] -= ours[2]
        ours[0] *= beta
        ours[0] += self.data_bottom
        self.spectra = ours


class _PaperTest:
    """The paper's test on consecutive updates ``|u_n - u_(n-1)| < tol``; in float32 the
    update against the rounding floor instead (the update is quantised there: 6e-8 near
    1, so consecutive updates are often equal long before a steady state)."""

    mixed = False  # the plain iteration never changes the step's result

    def __init__(self, tol: float, floor: float | None) -> None:
        self.tol, self.floor = tol, floor
        self.previous = self.change = math.nan

    def __call__(self, n: int, update: float, new: np.ndarray, residual: np.ndarray):
        stop = None
        if n > 1:
            self.change = abs(update - self.previous)
            if self.floor is not None:
                stop = "floor" if update < self.floor else None
            elif self.change < self.tol:
                stop = "tol"
        self.previous = update
        return stop


class _AndersonTest:
    """Anderson's rule: stop when the residual (the plain step's update) is below the
    tolerance, else mix ``new`` in place once the plain iteration has settled: the update
    below :data:`ANDERSON_START` and contracting steadily (:data:`ANDERSON_SETTLE`,
    :data:`ANDERSON_STEADY`).

    Until mixing starts the steps are the plain iteration's, and the paper's test stops
    them where it would stop ``iteration='plain'`` (the same result). Where mixing stalls
    (no new smallest residual for :data:`ANDERSON_PATIENCE` steps, as on a sharp
    interface pinned to the grid, where the map is nearly non-smooth), the gap goes on
    with plain steps and the paper's test.
    """

    def __init__(self, params: SolverParameters, floor: float | None, shape, dtype) -> None:
        self.tol = params.residual_tol if floor is None else max(params.residual_tol, floor)
        self.mixer = AndersonMixer(shape, dtype, params.depth)
        self.plain = _PaperTest(params.tol, floor)
        self.best = math.inf
        self.since_best = 0
        self.stalled = False
        self.mixing = False
        self.mixed = False  # whether the last call changed ``new``
        self.updates: list[float] = []  # the last ANDERSON_SETTLE + 1 plain updates
        self.change = math.nan

    def settled(self, update: float) -> bool:
        """Whether mixing may start (it goes on once started)."""
        self.updates = [*self.updates[-ANDERSON_SETTLE:], update]
        if update >= ANDERSON_START or len(self.updates) <= ANDERSON_SETTLE:
            return False
        u = self.updates
        ratios = [b / a if a > 0 else math.inf for a, b in zip(u[:-1], u[1:], strict=True)]
        return max(ratios) < 1.0 and max(ratios) - min(ratios) < ANDERSON_STEADY

    def __call__(self, n: int, update: float, new: np.ndarray, residual: np.ndarray):
        self.mixed = False
        if update < self.tol:
            return "residual"
        self.mixing = self.mixing or self.settled(update)
        if self.stalled or not self.mixing:  # plain steps: the paper's test stops them
            stop = self.plain(n, update, new, residual)
            self.change = self.plain.change
            return stop
        if update < self.best:
            self.best, self.since_best = update, 0
        else:
            self.since_best += 1
        if self.since_best >= ANDERSON_PATIENCE:
            self.stalled = True  # this step is taken as it is: a plain step
            self.plain.previous = update  # the paper's test compares plain steps only
            return None
        self.mixer.mix(new, residual)
        self.mixed = True
        return None


def _stopping_rule(params: SolverParameters, dtype: np.dtype, shape):
    """The per-step rule of ``params.iteration``: ``rule(n, update, new, residual)`` gives
    the name of the test that stops the loop, or None (and may mix ``new``)."""
    floor = FLOAT32_FLOOR if dtype == np.float32 else None
    if params.iteration == "anderson":
        return _AndersonTest(params, floor, shape, dtype)
    return _PaperTest(params.tol, floor)


def _thinnest(slab: np.ndarray) -> int:
    """Fewest inside cells (phi > 0) on any plane of a slab."""
    return int((slab > 0).sum(axis=(1, 2)).min())
