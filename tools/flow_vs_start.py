"""Why the default's flow does not beat its own start at 2 mm gaps: the measurements.

Run from the repository root::

    python tools/flow_vs_start.py                 # sphere and torus, K = 2 (a minute)
    python tools/flow_vs_start.py torus 2 4

For each shape and K (the surface study's phantoms and kept slices,
docs/make_surface_study.py) it prints:

- ``contour``: the RMS distance (mm) of the solved planes' zero-level contours (found
  on ``atanh(phase)``, sub-pixel) to the true surface, after the flow and in its start,
  and the same for the slice planes;
- ``oracle``: the surface RMS (mm, meshed from the phase, 150 Taubin passes) of the
  start's reconstruction with the true signed distance put into its solved planes
  (``sections``), and into every plane (``all planes``): how far better solved planes
  alone could take the surface.

docs/method.md ("What the flow adds over its own start") quotes them.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "docs"))

import make_surface_study as study  # noqa: E402
from skimage import measure  # noqa: E402

from fracrecon.mesh import smooth_mesh  # noqa: E402
from fracrecon.pipeline import cubic_steps, reconstruct  # noqa: E402
from fracrecon.presets import DEFAULTS, solver_values  # noqa: E402
from fracrecon.solver import SolverParameters  # noqa: E402


def rebuild(masks, **options):
    params = SolverParameters(**solver_values({**DEFAULTS, **options}, nh=cubic_steps(masks)))
    return reconstruct(masks, params)


def contour_rms(rec, phantom) -> tuple[float, float]:
    """RMS distance (mm) to the true surface of the solved planes' and the slices' contours."""
    phase, (y0, _, x0, _) = rec.window_phase, rec.window
    errors: dict[bool, list] = {True: [], False: []}
    for p in range(phase.shape[0]):
        psi = np.arctanh(np.clip(phase[p].astype(float), -0.999999, 0.999999))
        for c in measure.find_contours(psi, 0.0):
            xyp = np.column_stack([c[:, 1] + x0, c[:, 0] + y0, np.full(len(c), 0.0)])
            xyp[:, 2] = rec.plane_positions[p]
            errors[p % rec.params.nh != 0].append(phantom.truth_distance(rec.stack.to_world(xyp)))
    return tuple(float(np.sqrt(np.mean(np.concatenate(errors[k]) ** 2))) for k in (True, False))


def true_distance_planes(rec, phantom, *, every: bool) -> None:
    """Put the true signed distance, through the slice profile, into the solved planes
    (and the slice planes too when ``every``)."""
    full = study.padded(phantom.stack)
    phase, (y0, y1, x0, x1) = rec.window_phase, rec.window
    scale = rec.params.cell / (math.sqrt(2.0) * rec.params.eps)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    for p in range(phase.shape[0]):
        if p % rec.params.nh == 0 and not every:
            continue
        position = rec.plane_positions[p]
        inside = full.images[int(np.argmin(np.abs(full.positions - position))), y0:y1, x0:x1] > 0
        points = full.to_world(
            np.column_stack([xx.ravel(), yy.ravel(), np.full(xx.size, position)])
        )
        distance = phantom.truth_distance(points).reshape(inside.shape)
        phase[p] = np.tanh(np.where(inside, distance, -distance) * scale)


def surface_rms(rec, phantom) -> float:
    mesh = smooth_mesh(rec.to_mesh(), DEFAULTS["smooth"])
    return study.surface_error(mesh, phantom.truth_distance).rms


def main() -> None:
    shapes = sys.argv[1].split(",") if len(sys.argv) > 1 else ["sphere", "torus"]
    ks = [int(k) for k in sys.argv[2:]] or [2]
    for shape in shapes:
        phantom = study.make_phantom(shape, spacing=study.SPACING, slice_spacing=1.0)
        for k in ks:
            masks, _ = study.kept_stack(phantom, k)
            flow, start = rebuild(masks), rebuild(masks, max_iter=0)
            (flow_solved, slices), (start_solved, _) = (
                contour_rms(flow, phantom),
                contour_rms(start, phantom),
            )
            print(
                f"{shape} K={k} contour: solved planes after the flow {flow_solved:.3f}, "
                f"in the start {start_solved:.3f}; slice planes {slices:.3f} mm"
            )
            line = f"{shape} K={k} oracle: start {surface_rms(start, phantom):.3f}"
            true_distance_planes(start, phantom, every=False)
            line += f", true sections {surface_rms(start, phantom):.3f}"
            true_distance_planes(start, phantom, every=True)
            print(f"{line}, true sections in all planes {surface_rms(start, phantom):.3f} mm")


if __name__ == "__main__":
    main()
