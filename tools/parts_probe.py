"""Per-part correspondence on a code-made rib cage: held-out Dice and volume.

Run from the repository root::

    python tools/parts_probe.py           # the table (a few seconds)
    python tools/parts_probe.py --time    # and part_blend's time on a 512x512 slice
    python tools/parts_probe.py --seed 7  # another draw of the ribs' angles and sizes

The rib cage: 12 curved tubes (6 a side, 4-8 mm thick) on 1 mm pixels, 128x128
slices, 161 slices 1 mm apart. Each rib is an arc of an ellipse round the chest's axis
in a plane tilted ``alpha`` against the slices (its own angle, 33-57 degrees), so its
section in a slice is a blob that slides ``1 / tan(alpha)`` mm per mm of height: 0.7
to 1.5 gap lengths a gap, more than its width. Every 10th slice is kept (10 mm gaps),
then every 20th (20 mm gaps); each gap is filled with ``nh`` = the gap in slices, and
the held-out planes (every plane between kept slices) are scored against the true
slices: Dice of the mask (distance > 0), the same on the mid-gap planes alone, and the
volume error of the held-out planes. Methods: the signed-distance blend and the
aligned blend (with the start's end depth, ``START_END_DEPTH``), :func:`part_blend`,
and nearest slice.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fracrecon.parts import match_parts, part_blend  # noqa: E402
from fracrecon.start import START_END_DEPTH, aligned_blend, sdf_blend  # noqa: E402

SHAPE = (161, 128, 128)  # z, y, x in mm (1 mm voxels)


def rib_cage(shape: tuple[int, int, int] = SHAPE, seed: int = 3) -> np.ndarray:
    """``(Z, Y, X)`` bool truth: 12 curved tubes crossing the slices obliquely."""
    rng = np.random.default_rng(seed)
    nz, ny, nx = shape
    truth = np.zeros(shape, dtype=bool)
    cy, cx = ny / 2, nx / 2
    t = np.linspace(-1.1, 1.1, 2400)
    for side in (-1.0, 1.0):
        for k in range(6):
            alpha = math.radians(35 + 4 * k + rng.uniform(-2, 2))
            rx, ry = rng.uniform(44, 54), rng.uniform(34, 42)
            z0 = 22 + 24 * k + (12 if side > 0 else 0) + rng.uniform(-3, 3)
            radius = rng.uniform(2.0, 4.0)
            line = np.stack(
                [
                    z0 + math.tan(alpha) * ry * np.sin(t),
                    cy + ry * np.sin(t),
                    cx + side * rx * np.cos(t),
                ],
                axis=1,
            )
            lo = np.maximum(np.floor(line.min(0) - radius - 1), 0).astype(int)
            hi = np.minimum(np.ceil(line.max(0) + radius + 2), shape).astype(int)
            if np.any(hi <= lo):
                continue
            grid = np.stack(
                np.meshgrid(*[np.arange(a, b) for a, b in zip(lo, hi, strict=True)], indexing="ij"),
                axis=-1,
            ).reshape(-1, 3)
            dist, _ = cKDTree(line).query(grid, distance_upper_bound=radius + 1)
            inside = grid[dist < radius]
            truth[inside[:, 0], inside[:, 1], inside[:, 2]] = True
    return truth


def fill(truth: np.ndarray, step: int, method: str) -> np.ndarray:
    """``(Z', Y, X)`` bool: the stack rebuilt from every ``step``-th slice of ``truth``."""
    kept = list(range(0, truth.shape[0], step))
    planes = []
    for z0, z1 in zip(kept[:-1], kept[1:], strict=True):
        bottom, top = truth[z0], truth[z1]
        if method == "nearest":
            theta = np.arange(step + 1) / step
            gap = np.where((theta <= 0.5)[:, None, None], bottom[None], top[None])
        else:
            blend = {"sdf": sdf_blend, "aligned": aligned_blend, "parts": part_blend}[method]
            gap = blend(bottom, top, step, end_depth=START_END_DEPTH) > 0
        planes.append(gap[:-1])
    planes.append(truth[kept[-1]][None])
    return np.concatenate(planes)


def scores(truth: np.ndarray, step: int, method: str) -> tuple[float, float, float]:
    """Held-out Dice, mid-plane Dice and held-out volume error (%)."""
    last = (truth.shape[0] - 1) // step * step
    rebuilt = fill(truth, step, method)
    z = np.arange(last + 1)
    held = z % step != 0
    mid = z % step == step // 2
    out = []
    for select in (held, mid):
        p, t = rebuilt[select], truth[: last + 1][select]
        out.append(2.0 * np.count_nonzero(p & t) / (np.count_nonzero(p) + np.count_nonzero(t)))
    p, t = rebuilt[held], truth[: last + 1][held]
    out.append(100.0 * (np.count_nonzero(p) / np.count_nonzero(t) - 1.0))
    return out[0], out[1], out[2]


def match_counts(truth: np.ndarray, step: int) -> tuple[int, int, int]:
    """Pairs, groups and parts with no partner over all gaps."""
    kept = list(range(0, truth.shape[0], step))
    counts = [0, 0, 0]
    for z0, z1 in zip(kept[:-1], kept[1:], strict=True):
        m = match_parts(truth[z0], truth[z1], gap_px=step)
        counts[0] += len(m.pairs)
        counts[1] += len(m.groups)
        counts[2] += len(m.unmatched_bottom) + len(m.unmatched_top)
    return counts[0], counts[1], counts[2]


def timing(
    size: int = 512, parts: int = 30, nh: int = 10, seed: int = 0
) -> tuple[int, float, float]:
    """Parts found, and seconds part_blend and aligned_blend take, on a ``size`` square
    slice of ``parts`` disks that each move their own way."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:size, :size]
    bottom = np.zeros((size, size), dtype=bool)
    top = np.zeros_like(bottom)
    for _ in range(parts):
        cy, cx = rng.uniform(40, size - 40, 2)
        r = rng.uniform(5, 15)
        dy, dx = rng.uniform(-12, 12, 2)
        bottom |= (yy - cy) ** 2 + (xx - cx) ** 2 < r * r
        top |= (yy - cy - dy) ** 2 + (xx - cx - dx) ** 2 < r * r
    part_blend(bottom, top, nh)  # warm
    start = time.perf_counter()
    part_blend(bottom, top, nh)
    elapsed = time.perf_counter() - start
    start = time.perf_counter()
    aligned_blend(bottom, top, nh, end_depth=START_END_DEPTH)
    aligned = time.perf_counter() - start
    n = int(match_parts(bottom, top).bottom_labels.max())
    return n, elapsed, aligned


def main(argv: list[str]) -> None:
    seed = int(argv[argv.index("--seed") + 1]) if "--seed" in argv else 3
    truth = rib_cage(seed=seed)
    print(f"rib cage {truth.shape}, seed {seed}, {truth.sum()} voxels")
    print("| gap | method | held-out Dice | mid-plane Dice | volume error % |")
    print("| --- | --- | --- | --- | --- |")
    for step in (10, 20):
        for method in ("sdf", "aligned", "parts", "nearest"):
            dice, mid, volume = scores(truth, step, method)
            print(f"| {step} mm | {method} | {dice:.3f} | {mid:.3f} | {volume:+.1f} |")
        pairs, groups, lone = match_counts(truth, step)
        print(f"  {step} mm gaps: {pairs} pairs, {groups} groups, {lone} parts with no partner")
    if "--time" in argv:
        n, elapsed, aligned = timing()
        print(f"part_blend on 512x512, {n} parts, nh=10: {elapsed:.2f} s")
        print(f"aligned_blend on the same: {aligned:.2f} s")


if __name__ == "__main__":
    main(sys.argv[1:])
