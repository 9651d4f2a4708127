"""How much memory a reconstruction needs, how much the machine has, and the check.

:func:`check_memory` runs before any gap is solved (``reconstruct(memory_limit=...)``,
``--max-memory``): a run estimated to need more than the limit, or than the memory
available now, stops with the figures and, for each stage that is too big (the solve,
the meshing), the options that lower that stage. The readers check what the pixels
decode to against the same limit before decoding them
(:func:`fracrecon.io._common.check_decoded_size`). The memory available now is
MemAvailable, capped by a cgroup limit and by the process's RLIMIT_AS.

Calibrated with tracemalloc (which sees numpy's buffers) on real runs of reconstruct()
with crop_margin=None and jobs=1, then phase_to_mesh() and write_mesh(), for stacks of
2..40 slices of 96x96..512x512 pixels, nh 6..10, nz 15..128, float64 and float32 (RSS
growth, ru_maxrss, agreed with tracemalloc within 5 % on three of them in the first
calibration). Estimate over measured peak: 0.97-1.06 for a gap solve alone; where
meshing dominates it depends on how good the face count guess is: 1.07-1.62 for the
disks of the calibration, which have fewer faces than the guess (1.09 for 40 slices
of 512x512, cropped); a surface with more faces than one smooth body (a disk whose
radius alternates along the stack) can come out below 1.

- a gap solve holds what :func:`fracrecon.solver.solve_memory` counts (the solver
  names its own arrays: boxes, half spectra and slabs);
- the stitched volume, (Z - 1) nh + 1 planes of float32 on the window, lives from the
  first solve to the end; the masks cost 1 byte a pixel of the stack and segmenting
  another byte for a moment; a gap's two +1/-1 slice phases are float64 on its window;
- meshing uses the volume's own -1 border as its padding (no copy); marching cubes,
  trimesh, the summary and the export cost about 185 bytes per triangle at the peak
  (least squares over the runs: 0.97 volumes + 183 B per face). The face count is
  guessed for one smooth body spanning the slices, 4 P (Y + X) + 2 Y X; a ragged,
  many-bodied surface has more.
- a worker process (jobs > 1) costs about 45 MiB before it solves anything: on the
  40-slice 512x512 series --jobs 2 peaks 84 MiB RSS (34 MiB PSS) above --jobs 1, for a
  fork server and two workers with numpy, scipy.fft and the solver imported (trimesh
  and scikit-image are not loaded there).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from .errors import ResourceError
from .solver import SolverParameters, solve_memory

__all__ = [
    "available_memory",
    "check_memory",
    "estimate_memory",
    "format_bytes",
    "mesh_faces",
    "resident_memory",
]

logger = logging.getLogger(__name__)

_MASK_BYTES = 2  # bytes per stack pixel while segmenting (the mask and a finite check)
#: the float32 volume (its border is the padding), and the float32 distance field of
#: ``--mesh-field distance`` (fracrecon.redistance) made from it; counted whichever is
#: meshed, so the estimate never falls short
_MESH_VOLUMES = 2.0
_MESH_BYTES_PER_FACE = 185
_WORKER_BYTES = 45 * 2**20


def _stages(
    stack_shape: tuple[int, int, int],
    params: SolverParameters,
    jobs: int,
    window: tuple[int, int] | None,
) -> tuple[int, int]:
    """Peak bytes of the solve stage and of the meshing stage (see estimate_memory)."""
    z, y, x = (int(n) for n in stack_shape)
    wy, wx = (y, x) if window is None else (int(window[0]), int(window[1]))
    gap = solve_memory((wy, wx), params)
    planes = max(z - 1, 1) * params.nh + 1
    volume = planes * wy * wx * 4
    starts = volume // 2  # the float16 starts kept for the anchored mesh field (the default)
    slices = _MASK_BYTES * z * y * x + 2 * wy * wx * 8
    parallel = max(1, min(int(jobs), z - 1))
    workers = parallel * _WORKER_BYTES if parallel > 1 else 0
    solve = volume + starts + slices + parallel * gap + workers
    mesh = (
        int(_MESH_VOLUMES * volume)
        + starts
        + _MESH_BYTES_PER_FACE * mesh_faces(stack_shape, params, window)
    )
    return int(solve), int(mesh + z * y * x)


def mesh_faces(
    stack_shape: tuple[int, int, int],
    params: SolverParameters,
    window: tuple[int, int] | None = None,
) -> int:
    """The face count guessed for the mesh: one smooth body spanning the slices,
    ``4 P (wy + wx) + 2 wy wx`` for ``P = (Z - 1) nh + 1`` planes."""
    z, y, x = (int(n) for n in stack_shape)
    wy, wx = (y, x) if window is None else (int(window[0]), int(window[1]))
    planes = max(z - 1, 1) * params.nh + 1
    return 4 * planes * (wy + wx) + 2 * wy * wx


def estimate_memory(
    stack_shape: tuple[int, int, int],
    params: SolverParameters,
    *,
    jobs: int = 1,
    window: tuple[int, int] | None = None,
) -> int:
    """Bytes a reconstruction of a stack of ``stack_shape`` needs at its peak, roughly.

    Parameters
    ----------
    stack_shape : (Z, Y, X) tuple of int
        Slices, rows and columns of the input stack.
    params : SolverParameters
        ``nh``, ``nz`` and ``dtype`` set the size of the gap solves and the volume.
    jobs : int
        Gaps solved at once (each in its own worker process when > 1).
    window : (wy, wx) tuple of int, optional
        In-plane size of the solve and volume window when it is known (the foreground
        box after cropping); default the whole slice, an upper bound.

    Returns
    -------
    int
        The larger of the solve stage (stitched volume, slice masks and ``jobs`` gap
        solves) and the meshing stage, in bytes; the input images already in memory are
        not counted. See the calibration notes above the function.
    """
    return max(_stages(stack_shape, params, jobs, window))


def _address_space_room() -> int | None:
    """Bytes of address space this process may still map under its RLIMIT_AS, or None
    (no limit, or no way to ask)."""
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, AttributeError, OSError, ValueError):
        return None
    if soft == resource.RLIM_INFINITY or soft < 0:
        return None
    try:
        with open("/proc/self/statm") as fh:
            mapped = int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return int(soft)
    return max(int(soft) - mapped, 0)


def available_memory(root: str | os.PathLike = "/") -> int | None:
    """Bytes this process can still allocate: MemAvailable, capped by a cgroup limit.

    ``root`` is where ``proc/meminfo`` and ``sys/fs/cgroup`` are looked up (another root
    for a test). ``None`` when the system does not say (no meminfo and no sysconf
    figure). A cgroup v2 ``memory.max`` (or v1 ``memory.limit_in_bytes``) caps the figure
    at the limit less the group's usage; ``max`` or a huge number is no limit. For the
    real root, this process's address-space limit (``ulimit -v``, RLIMIT_AS) less what
    it has mapped caps it too.
    """
    base = Path(root)
    available = None
    try:
        with open(base / "proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    available = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    if available is None:
        try:
            available = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (AttributeError, ValueError, OSError):
            available = None
    for limit_file, usage_file in (
        ("sys/fs/cgroup/memory.max", "sys/fs/cgroup/memory.current"),
        (
            "sys/fs/cgroup/memory/memory.limit_in_bytes",
            "sys/fs/cgroup/memory/memory.usage_in_bytes",
        ),
    ):
        try:
            limit_text = (base / limit_file).read_text().strip()
            usage = int((base / usage_file).read_text().strip())
        except (OSError, ValueError):
            continue
        if limit_text.isdigit() and int(limit_text) < 2**60:  # "max" or a huge number: none
            room = max(int(limit_text) - usage, 0)
            available = room if available is None else min(available, room)
        break
    if Path(root) == Path("/"):
        room = _address_space_room()
        if room is not None:
            available = room if available is None else min(available, room)
    return available


def resident_memory() -> int | None:
    """Bytes of this process resident in memory now (Linux ``/proc/self/statm``), else its
    peak so far (``ru_maxrss``), else None."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError, AttributeError):
        pass
    try:
        import resource
        import sys

        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    except (ImportError, OSError, AttributeError):
        return None
    return int(peak) if sys.platform == "darwin" else int(peak) * 1024  # bytes / KiB


def format_bytes(n: float) -> str:
    """``1536`` -> ``'1.5 KiB'``: binary units, three significant figures."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < (1024 if unit == "B" else 1000) or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1024
    raise AssertionError("unreachable")  # pragma: no cover


def check_memory(
    stack_shape: tuple[int, int, int],
    params: SolverParameters,
    *,
    limit: int | None = None,
    jobs: int = 1,
    window: tuple[int, int] | None = None,
    held: int = 0,
) -> int:
    """Refuse a run whose :func:`estimate_memory` exceeds ``limit`` or the free memory.

    Parameters
    ----------
    stack_shape : (Z, Y, X) tuple of int
    params : SolverParameters
    window : (wy, wx) tuple of int, optional
        In-plane size of the crop window (default: the whole slice).
    limit : int, optional
        Bytes the run may use (``--max-memory``); default :func:`available_memory`
        (no check when that is unknown).
    jobs : int
        Gaps solved at once.
    held : int
        Bytes the process holds already (:func:`resident_memory`: the interpreter, its
        libraries, the input slices), counted against an explicit ``limit`` so that the
        limit bounds the whole process; the memory available now excludes them anyway.

    Returns
    -------
    int
        The estimate, in bytes.

    Raises
    ------
    ResourceError
        The estimate exceeds the limit; the message gives both figures and the options
        that reduce the need.
    """
    solve, mesh = _stages(stack_shape, params, jobs, window)
    need = max(solve, mesh)
    if limit is None:
        limit = available_memory()
        room = None if limit is None else f"the memory available now ({format_bytes(limit)})"
    elif held > 0:
        given, limit = int(limit), max(int(limit) - int(held), 0)
        if limit == 0:
            raise ResourceError(
                f"this process already holds {format_bytes(held)} (the interpreter, its "
                f"libraries and the input), more than the --max-memory limit "
                f"({format_bytes(given)}); the run needs about {format_bytes(need)} more: "
                f"give --max-memory {format_bytes(held + need)} or more"
            )
        room = (
            f"the {format_bytes(limit)} that the --max-memory limit ({format_bytes(given)}) "
            f"leaves beside the {format_bytes(held)} this process holds"
        )
    else:
        room = f"the --max-memory limit ({format_bytes(limit)})"
    if limit is None or need <= limit:
        shown = "unknown" if limit is None else format_bytes(limit)
        logger.info("memory estimate %s (limit %s)", format_bytes(need), shown)
        return need
    z, y, x = stack_shape
    raise ResourceError(
        f"the run needs about {format_bytes(need)} for {z} slices of {y}x{x} pixels, more "
        f"than {room}; "
        + _advice((solve, mesh), limit, stack_shape, params, jobs=jobs, window=window)
    )


def _advice(
    stages: tuple[int, int],
    limit: int,
    stack_shape: tuple[int, int, int],
    params: SolverParameters,
    *,
    jobs: int,
    window: tuple[int, int] | None,
) -> str:
    """What lowers each stage (solve, meshing) that needs more than ``limit``: the
    options that act on that stage, and only those."""
    solve, mesh = stages
    z = int(stack_shape[0])
    nh = f"fewer --nh (now {params.nh}; the volume has (Z - 1) nh + 1 planes)"
    advice = []
    if solve > limit:
        cures = []
        if params.dtype == "float64":
            cures.append("--dtype float32 (halves the solver arrays)")
        cures.append(f"a smaller --nz (now {params.nz}, at least nh + 3 = {params.nh + 3})")
        cures.append(nh)
        if min(jobs, z - 1) > 1:  # only then are gaps solved at once
            cures.append(f"fewer --jobs (now {jobs})")
        advice.append(f"reduce the solve ({format_bytes(solve)}) with " + ", ".join(cures))
    if mesh > limit:  # --dtype, --nz and --jobs do not change the meshing
        faces = mesh_faces(stack_shape, params, window)
        advice.append(
            f"{'the meshing' if advice else 'reduce the meshing'} ({format_bytes(mesh)}, "
            f"about {faces:,} faces) with {'fewer --nh' if advice else nh}, or slices "
            "cropped to the object"
        )
    return "; ".join(advice)
