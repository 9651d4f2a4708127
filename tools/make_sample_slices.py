"""Write the seed paper's Section 4 test slices, and a moving disk, as 64x64 PNG masks.

Usage::

    python tools/make_sample_slices.py [OUT_DIR]

``OUT_DIR`` defaults to ``sample_slices/`` at the repository root. Each case is a pair
``<case>_top.png`` / ``<case>_bottom.png`` of 8-bit images, 0 outside and 255 inside. Pixel
(row j, column i) has its centre at ``x = (i + 0.5) / 64``, ``y = (j + 0.5) / 64`` on the unit
square (x along columns, y along rows) and is inside where the paper's inequality holds.
``README.md`` in the same folder lists the cases with their foreground pixel counts.
The output is deterministic: a rerun writes byte-identical files.

Besides the paper's cases there is ``moving_disk``: a disk of radius 0.15 that moves
0.5 sideways between the two slices, more than its diameter, so the two sections do not
overlap at all (a vessel crossing the slices at a shallow angle; the phantom
:func:`fracrecon.phantoms.moving_disk` is the same in 3D).

Reference: Choi & Lee, "Three-dimensional volume reconstruction based on modified
fractional Cahn-Hilliard equation", Section 4 (Figures 2-6).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

N = 64
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "sample_slices"


@dataclass(frozen=True)
class Ellipse:
    """Inside where ``sqrt(wx (x - cx)^2 + wy (y - cy)^2) < r`` (a disk when wx = wy = 1)."""

    cx: float
    cy: float
    r: float
    wx: float = 1.0
    wy: float = 1.0

    def inside(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.sqrt(self.wx * (x - self.cx) ** 2 + self.wy * (y - self.cy) ** 2) < self.r

    def formula(self) -> str:
        def term(w: float, v: str, c: float) -> str:
            return f"({v}-{c:g})^2" if w == 1.0 else f"{w:g}({v}-{c:g})^2"

        return f"sqrt({term(self.wx, 'x', self.cx)} + {term(self.wy, 'y', self.cy)}) < {self.r:g}"


@dataclass(frozen=True)
class Square:
    """Inside where ``lo <= x <= hi`` and ``lo <= y <= hi``."""

    lo: float
    hi: float

    def inside(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return (x >= self.lo) & (x <= self.hi) & (y >= self.lo) & (y <= self.hi)

    def formula(self) -> str:
        return f"(x, y) in [{self.lo:g}, {self.hi:g}]^2"


Shape = Ellipse | Square


@dataclass(frozen=True)
class Case:
    name: str
    figure: str
    top: tuple[Shape, ...]
    bottom: tuple[Shape, ...]


CASES: tuple[Case, ...] = (
    Case("oblique", "Fig. 2, 3", (Ellipse(0.6, 0.5, 0.2),), (Ellipse(0.4, 0.5, 0.2),)),
    Case("cylinder", "Fig. 4", (Ellipse(0.5, 0.5, 0.2),), (Ellipse(0.5, 0.5, 0.2),)),
    Case(
        "two_cylinders",
        "Fig. 5",
        (Ellipse(0.38, 0.38, 0.15), Ellipse(0.62, 0.62, 0.15)),
        (Ellipse(0.38, 0.38, 0.15), Ellipse(0.62, 0.62, 0.15)),
    ),
    Case(
        "fig6a",
        "Fig. 6 (a)",
        (Ellipse(0.5, 0.5, 0.2, wy=0.5),),
        (Ellipse(0.5, 0.5, 0.2, wx=0.5),),
    ),
    Case("fig6b", "Fig. 6 (b)", (Ellipse(0.5, 0.5, 0.2),), (Square(0.2, 0.8),)),
    Case(
        "fig6c",
        "Fig. 6 (c)",
        (Ellipse(0.3, 0.3, 0.15, wy=0.5), Ellipse(0.7, 0.7, 0.15, wy=0.5)),
        (Ellipse(0.5, 0.5, 0.3, wx=0.5),),
    ),
    Case(
        "fig6d",
        "Fig. 6 (d)",
        (
            Ellipse(0.3, 0.5, 0.12, wy=0.5),
            Ellipse(0.7, 0.3, 0.12, wy=0.5),
            Ellipse(0.7, 0.7, 0.12, wy=0.5),
        ),
        (Ellipse(0.5, 0.5, 0.3, wx=0.5),),
    ),
    Case("moving_disk", "none (ours)", (Ellipse(0.75, 0.5, 0.15),), (Ellipse(0.25, 0.5, 0.15),)),
)


def rasterize(shapes: Sequence[Shape], n: int = N) -> np.ndarray:
    """``(n, n)`` uint8 image, 255 where a pixel centre lies in any of ``shapes``, else 0."""
    centres = (np.arange(n) + 0.5) / n
    y, x = np.meshgrid(centres, centres, indexing="ij")  # y along rows, x along columns
    inside = np.zeros((n, n), dtype=bool)
    for shape in shapes:
        inside |= shape.inside(x, y)
    return np.where(inside, 255, 0).astype(np.uint8)


def _readme(rows: list[tuple[Case, int, int]]) -> str:
    lines = [
        "# Sample slices: the seed paper's Section 4 test cases, and a moving disk",
        "",
        "Made by `tools/make_sample_slices.py` (do not edit by hand; rerun the script).",
        f"Each PNG is {N}x{N}, 8-bit, 0 outside and 255 inside. Pixel (row j, column i) has",
        f"its centre at x = (i + 0.5)/{N}, y = (j + 0.5)/{N} on the unit square (x along",
        "columns, y along rows) and is inside where the formula holds; a slice with several",
        "formulas is their union. Counts are foreground pixels.",
        "",
        "`moving_disk` is not in the paper: its disk moves by more than its diameter between",
        "the two slices, so the sections do not overlap (a vessel crossing the slices at a",
        "shallow angle; `fracrecon.phantoms.moving_disk` is the same in 3D).",
        "",
        "| files | paper | top formula | bottom formula | top pixels | bottom pixels |",
        "|---|---|---|---|---|---|",
    ]
    for case, n_top, n_bottom in rows:
        top = "; ".join(s.formula() for s in case.top)
        bottom = "; ".join(s.formula() for s in case.bottom)
        lines.append(
            f"| `{case.name}_top.png` / `{case.name}_bottom.png` | {case.figure} "
            f"| {top} | {bottom} | {n_top} | {n_bottom} |"
        )
    lines.append("")
    return "\n".join(lines)


def write_samples(out_dir: Path) -> list[Path]:
    """Write every case's PNG pair and ``README.md`` into ``out_dir``; return the paths."""
    from skimage.io import imsave

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    rows: list[tuple[Case, int, int]] = []
    for case in CASES:
        counts = []
        for side, shapes in (("top", case.top), ("bottom", case.bottom)):
            image = rasterize(shapes)
            path = out_dir / f"{case.name}_{side}.png"
            imsave(path, image, check_contrast=False)
            written.append(path)
            counts.append(int(np.count_nonzero(image)))
        rows.append((case, counts[0], counts[1]))
    readme = out_dir / "README.md"
    readme.write_text(_readme(rows), encoding="utf-8")
    written.append(readme)
    return written


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "out_dir",
        nargs="?",
        type=Path,
        default=DEFAULT_OUT,
        help=f"output folder (default: {DEFAULT_OUT})",
    )
    args = parser.parse_args(argv)
    for path in write_samples(args.out_dir):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
