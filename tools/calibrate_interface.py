"""Measure how wide the equilibrium interface of the fractional scheme is, for each s.

Run from the repository root::

    python tools/calibrate_interface.py

For each order ``s`` it relaxes a flat interface (a periodic band, no slices) with
:class:`fracrecon.solver.SpectralCH` at ``eps = (W h / c)^s`` (``c = 2 sqrt 2 atanh 0.9``,
so at ``s = 1`` this is the tanh profile of width ``W`` cells) and measures the distance
from phi = -0.9 to phi = 0.9 in cells. The printed ratios, divided by the ratio at
``s = 1``, are :data:`fracrecon.solver.INTERFACE_STRETCH`: how much wider than ``W`` the
interface of order ``s`` comes out, which :func:`fracrecon.solver.interface_eps` divides
out so that ``--interface W`` means W cells at every s.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from fracrecon.solver import PAPER_CELL, SolverParameters, SpectralCH  # noqa: E402

PROFILE = 2.0 * math.sqrt(2.0) * math.atanh(0.9)


def interface_cells(s: float, eps: float, *, n: int = 256, max_steps: int = 8000) -> float:
    """-0.9..0.9 width (cells) of the relaxed flat interface of order ``s`` at ``eps``."""
    params = SolverParameters(s=s, eps=eps, nh=2, nz=5, dt=0.1)
    shape = (2, 2, n)
    x = np.arange(n)
    phi = np.where(np.abs(x - n / 2) < n / 4, 1.0, -1.0)[None, None, :] * np.ones(shape)
    ch = SpectralCH(shape, params, workers=1)
    out = np.empty_like(phi)
    for _ in range(max_steps):
        new = ch.step(phi, out=out)
        change = float(np.abs(new - phi).max())
        phi, out = new, phi
        if change < 1e-10:
            break
    rising = phi[0, 0, n // 8 : 3 * n // 8]  # the left interface, -1 -> +1
    cells = np.arange(rising.size)
    return float(np.interp(0.9, rising, cells) - np.interp(-0.9, rising, cells))


def main() -> None:
    width = 4.0
    ratios = {}
    for s in np.round(np.arange(0.2, 1.0001, 0.05), 2):
        eps = (width * PAPER_CELL / PROFILE) ** s
        n = 512 if s < 0.35 else 256  # the widest interfaces need a longer band
        ratios[float(s)] = interface_cells(float(s), eps, n=n) / width
    reference = ratios[1.0]
    print("INTERFACE_STRETCH = (")
    for s, ratio in ratios.items():
        print(f"    ({s:.2f}, {ratio / reference:.4f}),")
    print(")")


if __name__ == "__main__":
    main()
