"""Write docs/accuracy.md: how well each method rebuilds removed slices of known shapes.

For every synthetic shape of :mod:`fracrecon.phantoms` (64 x 64 slices, anisotropic
spacing; the rib cage on 96 x 96, :data:`SIZE_FACTOR`) and every K in {2, 4, 8}, keep
every K-th slice, reconstruct the others with every method (fch and fch-sdf at s =
0.25, 0.5, 1; nearest; sdf; mci when ITK's module is installed) and score them
(:func:`fracrecon.evaluate.evaluate`). Two smaller studies follow: the grid steps per
gap (``nh``) and the z box (``nz``). The summary paragraphs are generated from the
measured numbers.

    python docs/make_accuracy.py              # about 10 minutes on 2 cores
    python docs/make_accuracy.py --quick      # small shapes, a smoke test of the script
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
from collections import defaultdict
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import scipy

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # the working tree's fracrecon, not an installed copy

import fracrecon  # noqa: E402
from fracrecon.baselines import BASELINES, mci_gap  # noqa: E402
from fracrecon.evaluate import evaluate, gap_steps  # noqa: E402
from fracrecon.phantoms import PHANTOMS, make_phantom  # noqa: E402
from fracrecon.pipeline import cubic_steps  # noqa: E402
from fracrecon.presets import DEFAULTS, solver_values  # noqa: E402
from fracrecon.segment import Segmentation  # noqa: E402
from fracrecon.solver import SolverParameters, box_planes, solve_gap  # noqa: E402

KS = (2, 4, 8)
S_VALUES = (0.25, 0.5, 1.0)
DEFAULT_NH = SolverParameters().nh
NZ_SHAPES = ("oblique_ellipsoid", "touching_blobs")
NZ_KS = (2, 4)
NZ_VARIANTS = ("min", None, 64)  # nh + 3, the default box, the paper's box
NH_KS = (2, 4, 8)
#: shapes sampled on more pixels than ``--size``: the rib cage on its own default of 96
#: at the default 64, so that its ribs are 4.1 to 6.8 mm thick on the 0.9 mm columns
SIZE_FACTOR = {"rib_cage": 1.5}

_OPTIONS: dict = {}

#: the row of ``fracrecon run``'s defaults (the start chosen by ``--init auto``, sdf slice
#: planes, cubic cells, a 0.75-cell interface, the start kept where a shape ends, the
#: anchored mesh field, 150 Taubin passes)
DEFAULT_ROW = "fch default"


def _methods() -> tuple[str, ...]:
    return ("fch", "fch-sdf", "nearest", "sdf", *(("mci",) if "mci" in BASELINES else ()))


def _init(options: dict) -> None:
    global KS, NH_KS
    _OPTIONS.update(options)
    KS = NH_KS = tuple(options["ks"])
    if "mci" in BASELINES:  # load ITK once per worker, outside the timed runs
        mci_gap(np.ones((4, 4), bool), np.ones((4, 4), bool), 2)


def _size(shape: str, size: int) -> int:
    """Slice size (pixels) of ``shape`` when the others are ``size``."""
    return int(round(size * SIZE_FACTOR.get(shape, 1.0)))


def _task(task: tuple) -> list[dict]:
    """One (study, shape, K, variant) evaluation, as plain record dicts."""
    study, shape, keep_every, variant = task
    phantom = make_phantom(shape, size=_size(shape, _OPTIONS["size"]))
    seg = Segmentation(label=1)
    if study == "main":
        methods, s_values, params, nz = _methods(), S_VALUES, SolverParameters(), None
    elif study == "nh":
        methods, s_values, nz = ("fch", "fch-sdf"), S_VALUES, None
        params = SolverParameters(nh=variant)
    else:  # nz
        methods, s_values, params, nz = ("fch",), S_VALUES, SolverParameters(), variant
    truth = {"truth_surface": phantom.truth_distance, "true_area": phantom.true_area}
    result = evaluate(
        phantom.stack,
        keep_every=keep_every,
        methods=methods,
        s=s_values,
        params=params,
        nz=nz,
        segmentation=seg,
        **(truth if study == "main" else {}),
    )
    records = [(record, None) for record in result.records]
    if study == "main":  # and fracrecon run's defaults, smoothed as run smooths them
        kept = phantom.stack.take(np.arange(0, len(phantom.stack), keep_every))
        # run's defaults (init auto among them), nh rounded up to a multiple of K as the
        # other rows are, so that the removed slices fall on solved planes
        nh = gap_steps(cubic_steps(kept), keep_every)
        defaults = SolverParameters(**solver_values(DEFAULTS, nh=nh))
        default = evaluate(
            phantom.stack, keep_every=keep_every, methods=["default"], s=DEFAULTS["s"],
            params=defaults, segmentation=seg, smooth=DEFAULTS["smooth"],
            mesh_field=DEFAULTS["mesh_field"], **truth,
        )  # fmt: skip
        records += [(record, DEFAULT_ROW) for record in default.records]
    rows = []
    for record, name in records:
        row = record.to_dict()
        row.update(study=study, shape=shape, variant=variant, slices=len(phantom.stack))
        if name is not None:
            row["method"] = name
        rows.append(row)
    return rows


def _tasks() -> list[tuple]:
    tasks = [("main", shape, k, None) for shape in PHANTOMS for k in KS]
    for shape in PHANTOMS:
        for k in NH_KS:
            for nh in sorted({k, 2 * k} - {gap_steps(DEFAULT_NH, k)}):
                tasks.append(("nh", shape, k, nh))
    for shape in NZ_SHAPES:
        for k in NZ_KS:
            for nz in NZ_VARIANTS:
                if nz is not None:  # the default box is the main study's
                    tasks.append(("nz", shape, k, nz))
    return tasks


# ---- formatting ---------------------------------------------------------------------


def _f(value, fmt: str) -> str:
    if value is None:
        return "inf" if fmt != "{}" else "-"
    return fmt.format(value)


def _or_dash(value, fmt: str) -> str:
    """A number that may not be known (no true surface or area): '-' then."""
    return "-" if value is None else fmt.format(value)


def _label(row: dict) -> str:
    return row["method"] if row["s"] is None else f"{row['method']} s={row['s']:g}"


def _table(rows: list[dict]) -> list[str]:
    lines = [
        "| method | s | Dice | Jaccard | HD95 mm | ASSD mm | volume error | surface RMS mm "
        "| surface p95 mm | area error | time s | iterations |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    best = max(r["dice"] for r in rows)
    for r in rows:
        dice = f"{r['dice']:.3f}"
        if r["dice"] == best:
            dice = f"**{dice}**"
        lines.append(
            f"| {r['method']} | {_f(r['s'], '{:g}') if r['s'] is not None else '-'} | {dice} "
            f"| {r['jaccard']:.3f} | {_f(r['hd95'], '{:.2f}')} | {_f(r['assd'], '{:.2f}')} "
            f"| {_f(r['rel_volume_error'], '{:+.1%}')} "
            f"| {_or_dash(r.get('surface_rms'), '{:.3f}')} "
            f"| {_or_dash(r.get('surface_p95'), '{:.3f}')} "
            f"| {_or_dash(r.get('area_error'), '{:+.1f}%')} "
            f"| {r['wall_time']:.2f} "
            f"| {r['iterations']} |"
        )
    return lines


def _mean(values) -> float:
    values = list(values)
    return statistics.fmean(values) if values else math.nan


def _summary(main: dict, nh_rows: list[dict], nz_rows: list[dict]) -> list[str]:
    """Paragraphs generated from the numbers."""
    cases = sorted(main)  # (shape, K)
    lines = []
    # 1. who wins
    wins_dice: dict[str, list] = defaultdict(list)
    wins_assd: dict[str, list] = defaultdict(list)
    for case in cases:
        rows = main[case]
        top = max(rows, key=lambda r: r["dice"])
        wins_dice[top["method"]].append(case)
        finite = [r for r in rows if r["assd"] is not None]
        if finite:
            wins_assd[min(finite, key=lambda r: r["assd"])["method"]].append(case)
    order = sorted(wins_dice, key=lambda m: -len(wins_dice[m]))
    parts = [f"{m} in {len(wins_dice[m])}" for m in order]
    lines.append(
        f"**Who wins.** Over the {len(cases)} cases ({len(PHANTOMS)} shapes x K = "
        f"{', '.join(map(str, KS))}), "
        f"the highest Dice is reached by {', '.join(parts)} (ties count for the first "
        "method listed in the table). By ASSD: "
        + ", ".join(
            f"{m} in {len(v)}" for m, v in sorted(wins_assd.items(), key=lambda kv: -len(kv[1]))
        )
        + "."
    )
    for k in KS:
        by_method = defaultdict(list)
        for (_shape, kk), rows in main.items():
            if kk != k:
                continue
            for r in rows:
                by_method[_label(r)].append(r["dice"])
        ranked = sorted(by_method.items(), key=lambda kv: -_mean(kv[1]))
        lines.append(
            f"- K = {k}: mean Dice over the shapes, best first: "
            + ", ".join(f"{name} {_mean(v):.3f}" for name, v in ranked[:5])
            + f"; worst: {ranked[-1][0]} {_mean(ranked[-1][1]):.3f}."
        )
    k_last = KS[-1]
    mean_at = {
        m: _mean(r["dice"] for (_, kk), rows in main.items() if kk == k_last for r in rows
                 if r["method"] == m)
        for m in ("nearest", "sdf")
    }  # fmt: skip
    if mean_at["sdf"] < mean_at["nearest"] - 0.1:
        lines.append(
            f"- At K = {k_last} the distance-based methods fall behind nearest (mean Dice "
            f"{mean_at['sdf']:.3f} against {mean_at['nearest']:.3f}): the first kept slice of "
            "every shape is empty, and an empty slice's signed distance is minus the image "
            "diagonal everywhere (`fracrecon.baselines.signed_distance`), so the blend stays "
            "outside until close to the non-empty slice and the cap is lost."
        )
    # 2. s
    fch_best_s = defaultdict(int)
    collapsed = []
    for case in cases:
        rows = [r for r in main[case] if r["method"] == "fch"]
        fch_best_s[max(rows, key=lambda r: r["dice"])["s"]] += 1
        for r in rows:
            if r["s"] == 1.0 and r["dice"] < 0.5:
                collapsed.append(f"{case[0]} K={case[1]} (Dice {r['dice']:.2f})")
    lines.append("")
    lines.append(
        "**Choosing s.** The best s for fch (linear start) is "
        + ", ".join(f"s = {s:g} in {n} cases" for s, n in sorted(fch_best_s.items()))
        + ". "
        + (
            f"At s = 1 with the default nh the reconstruction loses most of the shape "
            f"(Dice < 0.5) in {len(collapsed)} of {len(cases)} cases: "
            + "; ".join(collapsed)
            + ". The control below shows why: between two equal disks (a straight "
            "cylinder, which every method should rebuild exactly) the s = 1 flow at "
            f"nh = {DEFAULT_NH} thins the middle plane and cuts it when the disks are a few "
            "cells across, and these shapes are that thin on the solver grid (one cell per "
            "pixel)."
            if collapsed
            else "s = 1 never lost the shape here."
        )
    )
    near = [
        abs(r["dice"] - next(x for x in main[c] if x["method"] == "nearest")["dice"])
        for c in cases
        for r in main[c]
        if r["method"] == "fch" and r["s"] < 1
    ]
    blend = [
        abs(r["dice"] - next(x for x in main[c] if x["method"] == "sdf")["dice"])
        for c in cases
        for r in main[c]
        if r["method"] == "fch-sdf" and r["s"] < 1
    ]
    lines.append(
        f"At s < 1 the phase sharpens within a few hundred steps and stays near its start: "
        f"the Dice of fch differs from nearest's by {_mean(near):.3f} on average (at most "
        f"{max(near):.3f}), and fch-sdf's from sdf's by {_mean(blend):.3f} (at most "
        f"{max(blend):.3f})."
    )
    lines += ["", *_control_table()]
    # 3. the start
    beats_both, beats_linear, beats_sdf, compared = 0, 0, 0, 0
    for case in cases:
        rows = main[case]
        sdf = next(r for r in rows if r["method"] == "sdf")
        for s in S_VALUES:
            lin = next(r for r in rows if r["method"] == "fch" and r["s"] == s)
            new = next(r for r in rows if r["method"] == "fch-sdf" and r["s"] == s)
            compared += 1
            beats_linear += new["dice"] > lin["dice"]
            beats_sdf += new["dice"] > sdf["dice"]
            beats_both += new["dice"] > max(lin["dice"], sdf["dice"])
    same_at_1 = sum(
        abs(
            next(r for r in main[c] if r["method"] == "fch" and r["s"] == 1.0)["dice"]
            - next(r for r in main[c] if r["method"] == "fch-sdf" and r["s"] == 1.0)["dice"]
        )
        < 1e-3
        for c in cases
    )
    lines.append("")
    lines.append(
        f"**The start (fch-sdf).** Over {compared} (shape, K, s) comparisons the "
        f"signed-distance start beats the linear start in {beats_linear}, the sdf baseline in "
        f"{beats_sdf}, and both of its parents in {beats_both}. At s = 1 both starts end at "
        f"the same Dice (within 0.001) in {same_at_1} of {len(cases)} cases: the flow forgets "
        "its start."
    )
    # 4. nh
    if nh_rows:
        lines.append("")
        diffs = defaultdict(list)
        for r in nh_rows:
            base = next(
                x
                for x in main[(r["shape"], r["keep_every"])]
                if x["method"] == r["method"] and x["s"] == r["s"]
            )
            if r["variant"] == r["keep_every"]:
                diffs[(r["method"], r["s"])].append(r["dice"] - base["dice"])
        text = ", ".join(f"{m} s={s:g} {_mean(v):+.3f}" for (m, s), v in sorted(diffs.items()) if v)
        lines.append(
            "**Choosing nh.** With nh = K (one plane per original slice, cells close to cubic "
            "at these spacings) instead of the default (nh = 10 rounded up to a multiple of "
            f"K), the mean Dice changes by: {text}."
        )
        fch_wins, detail = 0, []
        for case in cases:
            pool = [r for r in main[case] if r["method"] in ("fch", "fch-sdf")]
            pool += [r for r in nh_rows if (r["shape"], r["keep_every"]) == case]
            best_fch = max(pool, key=lambda r: r["dice"])
            best_base = max(
                (r for r in main[case] if r["method"] not in ("fch", "fch-sdf", DEFAULT_ROW)),
                key=lambda r: r["dice"],
            )
            fch_wins += best_fch["dice"] > best_base["dice"]
            detail.append(
                f"{case[0]} K={case[1]}: {_label(best_fch)} nh={best_fch['nh']} "
                f"{best_fch['dice']:.3f} vs {best_base['method']} {best_base['dice']:.3f}"
            )
        lines.append(
            f"Choosing s, nh and the start per case after the fact (an upper bound on what "
            f"tuning can give), the best fch configuration beats the best baseline in "
            f"{fch_wins} of {len(cases)} cases: " + "; ".join(detail) + "."
        )
    # 5. nz
    if nz_rows:
        lines.append("")
        ties, zero_ties, verdicts = 0, 0, defaultdict(int)
        margins = []
        for shape in NZ_SHAPES:
            for k in NZ_KS:
                for s in S_VALUES:
                    rows = {v: _nz_row(main, nz_rows, shape, k, s, v) for v in NZ_VARIANTS}
                    top = max(r["dice"] for r in rows.values())
                    winners = [v for v, r in rows.items() if r["dice"] >= top - 1e-3]
                    if len(winners) == len(NZ_VARIANTS):
                        ties += 1
                        zero_ties += top < 1e-3
                        continue
                    verdicts[" and ".join(_box_name(v) for v in winners)] += 1
                    margins.append(
                        f"{shape} K={k} s={s:g}: "
                        + ", ".join(f"{_box_name(v)} {r['dice']:.3f}" for v, r in rows.items())
                    )
        total = len(NZ_SHAPES) * len(NZ_KS) * len(S_VALUES)
        text = (
            f"**The z box.** In {ties} of {total} (shape, K, s) runs of fch the three boxes "
            f"give the same Dice (within 0.001; in {zero_ties} of them all three lose the "
            "shape, Dice 0)"
        )
        if verdicts:
            text += (
                "; in the others the best box is "
                + ", ".join(f"{v} ({n})" for v, n in sorted(verdicts.items(), key=lambda x: -x[1]))
                + ". Dice by box where they differ: "
                + "; ".join(margins)
                + "."
            )
        lines.append(text + " Times and iterations are in the table at the end.")
    # 6. time
    lines.append("")
    times = defaultdict(list)
    for rows in main.values():
        for r in rows:
            times[_label(r)].append(r["wall_time"])
    lines.append(
        "**Cost.** Median reconstruction time per case: "
        + ", ".join(f"{name} {statistics.median(v):.2f} s" for name, v in times.items())
        + "."
    )
    return lines


def _box_name(variant) -> str:
    return {"min": "nh + 3", None: "the default", 64: "nz 64"}[variant]


def _nz_row(main: dict, nz_rows: list[dict], shape: str, k: int, s: float, variant) -> dict:
    """fch at (shape, K, s) in box ``variant`` (None: the default box of the main study)."""
    if variant is None:
        pool = main[(shape, k)]
    else:
        pool = [x for x in nz_rows if x["shape"] == shape and x["keep_every"] == k]
        pool = [x for x in pool if x["variant"] == variant]
    return next(x for x in pool if x["method"] == "fch" and x["s"] == s)


def _control_table() -> list[str]:
    """Thinnest plane of fch at s = 1 between two equal disks (a straight cylinder)."""
    lines = [
        f"Control: fch between two equal disks, nh = {DEFAULT_NH}, default box; inside "
        "cells of the thinnest solved plane against the disk's.",
        "",
        "| disk radius (cells) | disk cells | s = 1 | s = 0.5 | nh = 4, s = 1 |",
        "| ---: | ---: | ---: | ---: | ---: |",
    ]
    y, x = np.indices((48, 48))
    for radius in (4, 6, 8, 12):
        disk = np.where(np.hypot(x - 23.5, y - 23.5) < radius, 1.0, -1.0)
        cells = []
        for s, nh in ((1.0, DEFAULT_NH), (0.5, DEFAULT_NH), (1.0, 4)):
            report = solve_gap(disk, disk, SolverParameters(s=s, nh=nh)).report
            cells.append(str(report.min_cross_section))
        lines.append(f"| {radius} | {int((disk > 0).sum())} | " + " | ".join(cells) + " |")
    return lines


def _write(path: Path, rows: list[dict], elapsed: float, options: dict) -> None:
    main = defaultdict(list)
    for r in rows:
        if r["study"] == "main":
            main[(r["shape"], r["keep_every"])].append(r)
    nh_rows = [r for r in rows if r["study"] == "nh"]
    nz_rows = [r for r in rows if r["study"] == "nz"]
    first = next(iter(main.values()))[0]
    size = options["size"]
    probe = make_phantom("torus", size=size)
    dy, dx = probe.stack.spacing
    dz = float(probe.stack.positions[1] - probe.stack.positions[0])
    out = [
        "# Accuracy: rebuilding removed slices of known shapes",
        "",
        "Generated by `python docs/make_accuracy.py` (do not edit by hand). Each shape of",
        "`fracrecon.phantoms` is sampled on "
        f"{size} x {size} slices of {dy:g} x {dx:g} mm pixels, {dz:g} mm apart (the rib cage",
        f"on {_size('rib_cage', size)} x {_size('rib_cage', size)}, so that its ribs are 4 to "
        "8 mm thick). `fracrecon",
        "evaluate` keeps every K-th slice, reconstructs the stack of kept slices with each",
        "method and scores only the removed slices against the truth (slices past the last",
        "kept one are not scored). Dice and Jaccard are pooled over the removed slices; HD95",
        "and ASSD are in mm between the contours of the removed slices placed in 3D; volume",
        "error is (predicted - true) / true pixels on those slices (definitions:",
        "`fracrecon/metrics.py`). `inf` means the method predicted nothing at all on the",
        "removed slices. The best Dice of each table is in bold.",
        "",
        "Surface RMS / p95 mm and area error: the mesh of the whole reconstruction against the",
        "shape's true surface (`fracrecon.metrics.surface_error`; area where it is known),",
        "unsmoothed except the `fch default` row. docs/surface-study.md compares every method",
        "smoothed and unsmoothed on 1 mm grids, with every surface lever of the defaults (cubic",
        "cells, the start, the interface width, s, the slice profile, the end rule, the mesh",
        "field, the smoothing, a finer solve grid) and 3D Slicer's surface of the raw label map;",
        'docs/method.md ("The defaults, and why") says what each was worth.',
        "",
        "`fch default` is `fracrecon run` with no solver flags (`fracrecon.presets.DEFAULTS`:",
        "the start `--init auto` chooses (fold, aligned or parts), sdf slice planes, cubic cells,",
        "a 0.75-cell interface at s = 0.5, the start kept where a shape ends, the solved planes",
        "meshed as signed distances held to the start's surface where the flow moved it within",
        "half a pixel, the Dice of that field's inside, 150 Taubin passes, a float32 solve; nh",
        "rounded up to a multiple of K).",
        "",
        "Solver of the other fch rows: the paper's scheme (dt 0.1, alpha 0.5, the paper's eps, tol",
        f"1e-12, max_iter 20000), nh = {DEFAULT_NH} rounded up to a multiple of K "
        f"(K = 2: {gap_steps(DEFAULT_NH, 2)}, 4: {gap_steps(DEFAULT_NH, 4)}, "
        f"8: {gap_steps(DEFAULT_NH, 8)}) so the removed slices fall on solved planes, the",
        f"default z box ({', '.join(str(box_planes(gap_steps(DEFAULT_NH, k))) for k in KS)} "
        "planes), the default foreground crop. "
        "`fch-sdf` is fch started from the signed-distance blend (`--init sdf`).",
        "mci (ITK's morphological contour interpolation, 3D Slicer's Fill between slices) "
        + (
            "is included."
            if "mci" in BASELINES
            else "is not included: `itk-morphologicalcontourinterpolation` was not installed."
        ),
        "",
        f"Machine: {platform.platform()}, {os.cpu_count()} CPUs, Python "
        f"{platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"fracrecon {fracrecon.__version__}; {options['jobs']} evaluations ran at once; "
        f"the whole script took {elapsed / 60:.1f} min. Times are the wall time of each",
        "reconstruction (not of scoring); mci's excludes the one-off load of ITK.",
        "",
        "## Summary",
        "",
        *_summary(main, nh_rows, nz_rows),
        "",
        "## Shapes",
        "",
    ]
    del first
    for shape in PHANTOMS:
        phantom = make_phantom(shape, size=_size(shape, size))
        out += [f"### {shape}", "", f"{phantom.description}; {len(phantom.stack)} slices.", ""]
        for k in KS:
            rows_k = main.get((shape, k))
            if not rows_k:
                continue
            r0 = rows_k[0]
            out += [
                f"K = {k} (nh {r0['nh']}, nz {r0['nz']}, {r0['scored_slices']} slices scored):",
                "",
                *_table(rows_k),
                "",
            ]
    if nh_rows:
        out += [
            "## Grid steps per gap (nh)",
            "",
            "fch and fch-sdf with nh = K and 2K against the default (nh = 10 rounded up to a",
            "multiple of K). nh is the gap height in solver cells whatever the physical",
            f"spacing; here a kept gap is K x {dz:g} mm against {dx:g} mm pixels, so nh = K "
            "is close to cubic cells. Dice (ASSD mm):",
            "",
        ]
        header = "| shape | K | method | s | " + " | ".join(["nh", "Dice", "ASSD"] * 3) + " |"
        out += [header, "| --- | ---: | --- | ---: |" + " ---: |" * 9]
        for shape in PHANTOMS:
            for k in NH_KS:
                for method in ("fch", "fch-sdf"):
                    for s in S_VALUES:
                        cells = []
                        variants = [
                            r
                            for r in nh_rows
                            if r["shape"] == shape
                            and r["keep_every"] == k
                            and r["method"] == method
                            and r["s"] == s
                        ]
                        base = [
                            x
                            for x in main.get((shape, k), [])
                            if x["method"] == method and x["s"] == s
                        ]
                        for r in sorted(variants + base, key=lambda r: r["nh"]):
                            cells += [str(r["nh"]), f"{r['dice']:.3f}", _f(r["assd"], "{:.2f}")]
                        cells += [""] * (9 - len(cells))
                        out.append(
                            f"| {shape} | {k} | {method} | {s:g} | " + " | ".join(cells) + " |"
                        )
        out.append("")
    if nz_rows:
        out += [
            "## The z box (nz)",
            "",
            "fch (linear start) in three boxes: the smallest (nh + 3 planes), the default",
            "(nh + 3 rounded up to a fast FFT size) and the paper's 64. Each cell: Dice,",
            "ASSD mm, time s, iterations (summed over the gaps).",
            "",
            "| shape | K | nh | s | nh + 3 | default | 64 |",
            "| --- | ---: | ---: | ---: | --- | --- | --- |",
        ]
        for shape in NZ_SHAPES:
            for k in NZ_KS:
                nh = gap_steps(DEFAULT_NH, k)
                for s in S_VALUES:
                    cells = []
                    for variant in NZ_VARIANTS:
                        r = _nz_row(main, nz_rows, shape, k, s, variant)
                        cells.append(
                            f"nz {r['nz']}: {r['dice']:.3f}, {_f(r['assd'], '{:.2f}')}, "
                            f"{r['wall_time']:.1f}, {r['iterations']}"
                        )
                    out.append(f"| {shape} | {k} | {nh} | {s:g} | " + " | ".join(cells) + " |")
        out.append("")
    path.write_text("\n".join(out).rstrip() + "\n")


def _init_main(options: dict) -> None:
    global KS, NH_KS
    KS = NH_KS = tuple(options["ks"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=64, help="slice size in pixels")
    parser.add_argument("--jobs", type=int, default=2, help="evaluations at once")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "accuracy.md")
    parser.add_argument(
        "--quick", action="store_true", help="32-pixel shapes, K = 2 and 4: a smoke test"
    )
    args = parser.parse_args(argv)
    options = {
        "size": 32 if args.quick else args.size,
        "jobs": args.jobs,
        "ks": (2, 4) if args.quick else KS,
    }
    _init_main(options)
    tasks = _tasks()
    started = time.perf_counter()
    rows: list[dict] = []
    context = get_context("spawn")
    with context.Pool(args.jobs, initializer=_init, initargs=(options,)) as pool:
        # the slowest (main, large K is fast) first for a better balance
        order = sorted(range(len(tasks)), key=lambda i: (tasks[i][0] != "main", tasks[i][2]))
        results = pool.imap(_task, [tasks[i] for i in order])
        for i, result in zip(order, results, strict=True):
            rows.extend(result)
            print(f"done {tasks[i]} ({time.perf_counter() - started:.0f} s)", file=sys.stderr)
    position = {task: n for n, task in enumerate(tasks)}
    rows.sort(key=lambda r: position[(r["study"], r["shape"], r["keep_every"], r["variant"])])
    _write(args.out, rows, time.perf_counter() - started, options)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
