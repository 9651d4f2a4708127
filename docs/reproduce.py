"""Rerun the seed paper's Section 4 cases; write docs/reproduction.md and docs/figures/.

Run from the repository root (needs matplotlib: ``pip install '.[plot]'``)::

    python docs/reproduce.py            # about five minutes on two cores

Every case is one gap between two of the paper's sample slices (sample_slices/),
reconstructed by :func:`fracrecon.reconstruct` with the paper's parameters (dt 0.1,
alpha 0.5, eps = 4h / (2 sqrt 2 atanh 0.9), h = 1/64, tol 1e-12, float64) on the whole
64x64 slice (no crop) in the paper's 64-plane z box, and again in fracrecon's default
box. The mesh is :meth:`Reconstruction.to_mesh` (:func:`fracrecon.phase_to_mesh`); the pictures are
:func:`fracrecon.preview.render_mesh`. The verdicts are computed from the numbers by the
rules in :func:`verdicts`, so a change in the solver shows up here when this is rerun.
A few extra runs check the readings behind the cases that differ (stopping test, units
of eps).
"""

from __future__ import annotations

import math
import platform
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fracrecon.io import read_stack  # noqa: E402
from fracrecon.mesh import summarize  # noqa: E402
from fracrecon.pipeline import reconstruct  # noqa: E402
from fracrecon.presets import PRESETS, solver_values  # noqa: E402
from fracrecon.preview import render_mesh, slice_contours  # noqa: E402
from fracrecon.segment import segment_to_mask_stack  # noqa: E402
from fracrecon.solver import PAPER_CELL, SolverParameters, box_planes, paper_eps  # noqa: E402

FIGURES = ROOT / "docs" / "figures"
REPORT = ROOT / "docs" / "reproduction.md"
SAMPLES = ROOT / "sample_slices"
PAPER_NZ = 64
SIZE = (480, 400)
#: The printed eps formula read with left-to-right precedence: 4h / 2 * sqrt 2 * atanh 0.9.
LITERAL_EPS = 4 * PAPER_CELL / 2 * math.sqrt(2) * math.atanh(0.9)


@dataclass(frozen=True)
class Run:
    """One gap solve: the sample pair and the solver parameters that differ from the paper's."""

    name: str
    s: float
    nh: int = 10
    nz: int | None = PAPER_NZ
    eps: float | None = None
    cell: float = PAPER_CELL
    tol: float = 1e-12
    max_iter: int = 20000

    @property
    def box(self) -> int:
        return self.nz if self.nz is not None else box_planes(self.nh)

    @property
    def stem(self) -> str:
        return f"{self.name}_nh{self.nh}_s{self.s:g}_nz{self.box}"


@dataclass
class Result:
    run: Run
    iterations: int
    stopped_by: str
    final_update: float
    bodies: int
    volume: float
    thinnest: int
    slice_area: int  # mean of the two slices'
    slice_areas: tuple[int, int]  # bottom, top
    jump: int  # most cells flipping between two neighbouring planes
    nearest_cells: int  # cells that differ from the nearest-slice fill
    nearest_planes: int  # planes on which they differ
    seconds: float
    inside: np.ndarray = field(repr=False)
    mesh: object = field(repr=False)
    stack: object = field(repr=False)
    masks: np.ndarray = field(repr=False)
    phase: np.ndarray = field(repr=False)

    @property
    def jump_percent(self) -> float:
        return 100.0 * self.jump / self.slice_area

    @property
    def narrowing(self) -> float:
        """Largest departure of a plane's inside area from the slices', in % of the slice."""
        areas = self.inside.sum(axis=(1, 2))
        return 100.0 * float(np.abs(areas - self.slice_area).max()) / self.slice_area


_CACHE: dict[Run, Result] = {}


def solve(run: Run) -> Result:
    """Reconstruct one case (cached), with the numbers the report needs."""
    if run in _CACHE:
        return _CACHE[run]
    pair = [SAMPLES / f"{run.name}_bottom.png", SAMPLES / f"{run.name}_top.png"]
    stack, _ = segment_to_mask_stack(read_stack(pair, default_slice_spacing=float(run.nh)))
    params = SolverParameters(**{  # --preset paper, with the run's own values
        **solver_values(PRESETS["paper"], nh=run.nh),
        "s": run.s, "nh": run.nh, "nz": run.nz, "eps": run.eps, "cell": run.cell,
        "tol": run.tol, "max_iter": run.max_iter,
    })  # fmt: skip
    started = time.perf_counter()
    rec = reconstruct(stack, params, crop_margin=None, jobs=1, workers=1)
    seconds = time.perf_counter() - started
    nearest = reconstruct(stack, params, method="nearest", crop_margin=None)
    mesh = rec.to_mesh()
    summary = summarize(mesh)
    inside = rec.window_phase > 0
    differs = inside != (nearest.window_phase > 0)
    gap = rec.gaps[0]
    result = Result(
        run=run,
        iterations=gap.iterations,
        stopped_by=gap.stopped_by,
        final_update=gap.final_update,
        bodies=summary.bodies,
        volume=summary.volume,
        thinnest=gap.min_cross_section,
        slice_area=int(round(inside[[0, -1]].sum() / 2)),
        slice_areas=(int(inside[0].sum()), int(inside[-1].sum())),
        jump=int(max((inside[k] ^ inside[k + 1]).sum() for k in range(run.nh))),
        nearest_cells=int(differs.sum()),
        nearest_planes=int(differs.any(axis=(1, 2)).sum()),
        seconds=seconds,
        inside=inside,
        mesh=mesh,
        stack=stack,
        masks=rec.masks,
        phase=rec.window_phase,
    )
    print(
        f"{run.stem:34s} eps={run.eps or 'paper'} cell={run.cell:g}: {result.iterations} it "
        f"({result.stopped_by}), {result.bodies} bodies, thinnest {result.thinnest}, "
        f"jump {result.jump}, {seconds:.1f} s",
        flush=True,
    )
    _CACHE[run] = result
    return result


@dataclass(frozen=True)
class Case:
    """One panel of one of the paper's figures."""

    panel: str
    run: Run
    paper: str
    view: tuple[float, float] = (25.0, -60.0)
    contours: bool = False


OBLIQUE_VIEW = (20.0, -75.0)
PAIR_VIEW = (25.0, -45.0)  # looking across the gap between the two cylinders

CASES = [
    Case("2(a)", Run("oblique", 1.0), "N_h = 10: the reconstruction succeeds (one body)",
         OBLIQUE_VIEW),
    Case("2(b)", Run("oblique", 1.0, nh=14),
         "N_h = 14: \"the reconstruction procedure fails\", the height is too large",
         OBLIQUE_VIEW),
    Case("3(a)", Run("oblique", 0.25),
         "s = 0.25 \"gives the artificial and awkward reconstruction result\"", OBLIQUE_VIEW),
    Case("3(b)", Run("oblique", 0.5),
         "s = 0.5 gives a smoother isosurface than s = 1 (\"the former case gives more smooth "
         "isosurface result\")", OBLIQUE_VIEW),
    Case("3(c)", Run("oblique", 1.0), "s = 1, the standard case", OBLIQUE_VIEW),
    Case("4(a)", Run("cylinder", 0.25),
         "s = 0.25 \"gives the more reasonable reconstruction result than others\""),
    Case("4(b)", Run("cylinder", 0.5), "s = 0.5 (compared in (a))"),
    Case("4(c)", Run("cylinder", 1.0), "s = 1 (compared in (a))"),
    Case("5(a)", Run("two_cylinders", 0.25),
         "fractional orders \"could prevent from changing topology (or emerging)\": two bodies",
         PAIR_VIEW),
    Case("5(b)", Run("two_cylinders", 0.5), "as (a): the two cylinders stay apart", PAIR_VIEW),
    Case("5(c)", Run("two_cylinders", 1.0), "s = 1 (implied by (a), (b)): the cylinders merge",
         PAIR_VIEW),
]  # fmt: skip
FIG6 = {
    "a": "an ellipse over the same ellipse turned 90 degrees",
    "b": "a disk over a square",
    "c": "two ellipses over one",
    "d": "three ellipses over one",
}
for _letter, _what in FIG6.items():
    for _s in (1.0, 0.5):
        CASES.append(
            Case(
                f"6({_letter}) s={_s:g}",
                Run(f"fig6{_letter}", _s),
                f'{_what}: "each case gives different reconstruction results" (no number to '
                "check; s not stated)",
                contours=True,
            )
        )


def picture(case: Case, result: Result, *, suffix: str = "") -> str:
    """Render one case to docs/figures (palette PNG); the path relative to docs/."""
    FIGURES.mkdir(exist_ok=True)
    path = FIGURES / f"{result.run.stem}{suffix}.png"
    lines = slice_contours(result.masks, result.stack) if case.contours else None
    run = result.run
    title = f"{run.name}  nh {run.nh}  s {run.s:g}  nz {run.box}"
    render_mesh(
        result.mesh, path, contours=lines, elev=case.view[0], azim=case.view[1],
        width=SIZE[0], height=SIZE[1], title=title,
    )  # fmt: skip
    _compress(path)
    return f"figures/{path.name}"


def _compress(path: Path) -> None:
    """Rewrite a PNG with a 64-colour palette (a few tens of kB instead of ~80)."""
    from PIL import Image

    with Image.open(path) as image:
        small = image.convert("RGB").quantize(colors=64, method=Image.Quantize.MEDIANCUT)
    small.save(path, optimize=True)


# ---------------------------------------------------------------- verdicts


def verdicts(results: dict[str, Result], default: dict[str, Result]) -> dict[str, tuple]:
    """(verdict, what this implementation gives) per panel, from the numbers."""
    out: dict[str, tuple] = {}
    r = results

    def topology(res: Result) -> str:
        word = "body" if res.bodies == 1 else "bodies"
        return f"{res.bodies} {word}, thinnest plane {_thinnest(res)} cells"

    out["2(a)"] = (
        "reproduces" if r["2(a)"].bodies == 1 else "differs",
        f"{topology(r['2(a)'])}",
    )
    broken = r["2(b)"].bodies >= 2 or r["2(b)"].thinnest == 0
    d = default["2(b)"]
    note = ""
    if broken and d.bodies == 1 and d.thinnest > 0:
        note = (
            f"; in the default box (nz = {d.run.box}) it holds ({topology(d)}): Figure 2 "
            "reproduces in the paper's 64-plane box only"
        )
    out["2(b)"] = (
        ("reproduces (64-plane box only)" if note else "reproduces") if broken else "differs",
        f"the neck breaks: {topology(r['2(b)'])}{note}",
    )
    s25, s5, s1 = r["3(a)"], r["3(b)"], r["3(c)"]
    staircase = s25.jump >= 2 * s1.jump
    out["3(a)"] = (
        "reproduces" if staircase else "differs",
        f"a staircase: the planes copy the nearest slice ({s25.nearest_cells} cells on "
        f"{s25.nearest_planes} plane(s) differ from the nearest-slice fill) and "
        f"{s25.jump_percent:.0f} % of the slice flips at the middle plane (s = 1: "
        f"{s1.jump_percent:.0f} %); {topology(s25)}",
    )
    smoother = s5.jump < s1.jump
    out["3(b)"] = (
        "reproduces" if smoother else "differs",
        f"the same staircase as s = 0.25 ({s5.jump_percent:.0f} % of the slice flips at the "
        f"middle plane, {s5.nearest_cells} cells on {s5.nearest_planes} plane(s) differ from "
        f"the nearest-slice fill); s = 1 is the smoothest ({s1.jump_percent:.0f} %)"
        if not smoother
        else f"largest jump {s5.jump_percent:.0f} % against {s1.jump_percent:.0f} % at s = 1",
    )
    out["3(c)"] = (
        "reference",
        f"smooth sweep, largest jump {s1.jump_percent:.0f} % of the slice; {topology(s1)}",
    )
    c25, c5, c1 = r["4(a)"], r["4(b)"], r["4(c)"]
    best = c25.narrowing <= min(c5.narrowing, c1.narrowing)
    tie = math.isclose(c25.narrowing, c5.narrowing, abs_tol=0.5)
    if best and tie:
        verdict = "partly"
        kept = (
            f"every plane has the slices' {c25.slice_area} cells"
            if c25.narrowing == 0
            else f"every plane within {c25.narrowing:.0f} % of the slices' area"
        )
        gives = (
            f"s = 0.25 keeps the straight cylinder ({kept}) while s = 1 narrows it by "
            f"{c1.narrowing:.0f} % (thinnest plane {_thinnest(c1)}); but s = 0.5 keeps it "
            f"as well (narrowing {c5.narrowing:.0f} %): both copy the slices"
        )
    else:
        verdict = "reproduces" if best else "differs"
        gives = (
            f"narrowing {c25.narrowing:.0f} % (s = 0.25), {c5.narrowing:.0f} % (0.5), "
            f"{c1.narrowing:.0f} % (1)"
        )
    out["4(a)"] = (verdict, gives)
    out["4(b)"] = ("see (a)", f"narrowing {c5.narrowing:.0f} %; {topology(c5)}")
    out["4(c)"] = ("see (a)", f"narrowing {c1.narrowing:.0f} %; {topology(c1)}")
    for panel in ("5(a)", "5(b)"):
        res = r[panel]
        out[panel] = (
            "reproduces" if res.bodies == 2 else "differs",
            f"{topology(res)}; the planes are the slices copied ({res.nearest_cells} cells "
            "differ from the nearest-slice fill)",
        )
    out["5(c)"] = (
        "reproduces" if r["5(c)"].bodies == 1 else "differs",
        f"merged: {topology(r['5(c)'])}",
    )
    for letter in FIG6:
        a, b = r[f"6({letter}) s=1"], r[f"6({letter}) s=0.5"]
        changed = int((a.inside != b.inside).sum())
        for res, panel in ((a, f"6({letter}) s=1"), (b, f"6({letter}) s=0.5")):
            out[panel] = (
                "not testable",
                f"{topology(res)}; largest jump {res.jump_percent:.0f} % of the slice; s = 1 "
                f"and s = 0.5 differ in {changed} cells",
            )
    return out


# ---------------------------------------------------------------- checks


def checks(box_differs: list[str]) -> list[str]:
    """Extra runs behind the differences: stopping test, units of eps, grid units."""

    def _at_most(change: float) -> str:
        # the stitched volume is float32: a change below its resolution near 1 reads 0
        resolution = float(np.finfo(np.float32).eps)
        return f"at most {change:.1e}" if change else f"less than {resolution:.0e} (float32)"

    lines = []
    base = solve(Run("oblique", 0.5))
    longer = solve(Run("oblique", 0.5, tol=0.0, max_iter=2000))
    change = float(np.abs(longer.phase - base.phase).max())
    flipped = int((longer.inside != base.inside).sum())
    lines.append(
        f"- **Stopping test.** The s = 0.5 oblique cylinder stops after {base.iterations} "
        f"steps with a last update of {base.final_update:.1e}. Running it on for "
        f"{longer.iterations} steps with the test switched off (`tol = 0`) changes phi by "
        f"{_at_most(change)} and flips {flipped} cells: the staircase is a steady state, "
        "not an early stop."
    )
    lit5 = solve(Run("oblique", 0.5, eps=LITERAL_EPS))
    lit1 = solve(Run("oblique", 1.0, eps=LITERAL_EPS))
    lit_two = solve(Run("two_cylinders", 1.0, eps=LITERAL_EPS))
    two = solve(Run("two_cylinders", 1.0))
    lines.append(
        f"- **Units of eps, printed formula.** fracrecon reads `eps = 4h/2 sqrt2 tanh^-1(0.9)` "
        f"as `4h / (2 sqrt 2 atanh 0.9)` = {paper_eps():.5f} (with it the s = 1 interface "
        "profile goes from -0.9 to 0.9 over four cells, the reading of the method notes). "
        "Read left to right, "
        f"`4h/2 * sqrt 2 * atanh 0.9` = {LITERAL_EPS:.5f} ({LITERAL_EPS / paper_eps():.2f} "
        f"times larger). With that eps, s = 0.5 does give a smooth neck on the oblique "
        f"cylinder (largest jump {lit5.jump_percent:.0f} % of the slice, thinnest plane "
        f"{lit5.thinnest} cells, {lit5.iterations} steps), so Figure 3(b)'s statement would "
        f"hold; but s = 1 then nearly cuts Figure 2(a) (thinnest plane {lit1.thinnest} "
        f"cells) and dissolves the two cylinders of Figure 5(c) into {lit_two.bodies} "
        f"pieces of volume {lit_two.volume:.0f} cells^3 (the slices' prism is "
        f"{two.slice_area * two.run.nh}), which is not what Figures 2 and 5 show. The "
        "standard reading "
        "is kept."
    )
    cell5 = solve(Run("oblique", 0.5, cell=1.0, max_iter=5000))
    cell1 = solve(Run("oblique", 1.0, cell=1.0, max_iter=2000))
    lines.append(
        "- **Units of eps, grid.** fracrecon keeps the paper's cell h = 1/64 (at 64x64 this "
        "is also the unit square, so the two readings of the box coincide here). Measured "
        "in cells instead (h = 1, `--cell-size 1`, eps scaled with it), the fractional term "
        "is 64^(2-2s) times stronger against the splitting's `2`: s = 0.5 then gives a "
        f"smooth neck (largest jump {cell5.jump_percent:.0f} %, thinnest {cell5.thinnest} "
        f"cells, {cell5.iterations} steps, stopped by {cell5.stopped_by}); but "
        "at s = 1 the scheme becomes the box-unit one with dt / 4096, the same evolution "
        f"in about 4096 times as many steps: after {cell1.iterations} steps it is still "
        f"moving (last update {cell1.final_update:.1e}, stopped by {cell1.stopped_by}). "
        "Nothing in the text points to this setting."
    )
    lines.append(
        "- **Parameters.** dt 0.1, alpha 0.5, tol 1e-12, N = 64, h = 1/64, N_h = 10 (14 for "
        "Figure 2(b)) as printed in Section 4; the sample slices are the printed formulas "
        "(sample_slices/README.md); float64; the whole slice is solved (no crop)."
    )
    lines.append(
        "- **The 64-plane box.** Every row above is in the paper's box (`--nz 64`); the "
        "default box column repeats each case in fracrecon's default box "
        f"(`fracrecon.solver.box_planes`: {box_planes(10)} planes for nh = 10, "
        f"{box_planes(14)} for nh = 14). Cases whose topology changes between the two boxes: "
        f"{', '.join(box_differs) or 'none'} (docs/box-study.md measures more boxes)."
    )
    return lines


# ---------------------------------------------------------------- report


def _thinnest(res: Result) -> str:
    """``thinnest / slice`` cells, or ``thinnest / bottom, top`` when the slices differ."""
    bottom, top = res.slice_areas
    return f"{res.thinnest} / {bottom}" + ("" if bottom == top else f", {top}")


def _cell(res: Result) -> str:
    return (
        f"{res.bodies} | {res.volume:.0f} | {res.iterations} ({res.stopped_by}) | "
        f"{_thinnest(res)} | {res.jump_percent:.0f} %"
    )


def _summary(verdict: dict[str, tuple], results: dict[str, Result]) -> list[str]:
    """The verdicts grouped, and what the s < 1 runs have in common, from the numbers."""
    groups: dict[str, list[str]] = {}
    for panel, (v, _) in verdict.items():
        if v != "see (a)":
            groups.setdefault(v, []).append(panel)
    lines = [f"- **{v}**: {', '.join(panels)}" for v, panels in groups.items()]
    fractional = [r for r in results.values() if r.run.s < 1]
    steps = max(r.iterations for r in fractional)
    planes = max(r.nearest_planes for r in fractional)
    share = max(100.0 * r.nearest_cells / r.inside.size for r in fractional)
    lines += [
        "",
        f"With the paper's eps every s < 1 run above stops within {steps} steps at a true "
        f"steady state (see *Stopping test* below) that differs from the nearest-slice fill "
        f"on at most {planes} plane(s) and {share:.1f} % of the slab's cells: at grid scale "
        "the fractional term is too weak to move the phase (docs/method.md, *The stopping "
        "test at s < 1*). That is why the fractional orders keep the two cylinders apart and "
        "the straight cylinder straight, why s = 0.25 looks awkward, and why s = 0.5 is not "
        "smoother than s = 1 on the oblique cylinder. Figure 6 has no claim a number can "
        "check; its pictures are below.",
    ]
    return lines


def main() -> None:
    started = time.perf_counter()
    results = {case.panel: solve(case.run) for case in CASES}
    default = {case.panel: solve(replace(case.run, nz=None)) for case in CASES}
    for old in FIGURES.glob("*.png"):
        if not old.name.startswith("usage_"):
            old.unlink()
    pictures, by_stem = {}, {}
    for case in CASES:  # Figure 3(c) is Figure 2(a): one picture
        stem = results[case.panel].run.stem
        if stem not in by_stem:
            by_stem[stem] = picture(case, results[case.panel])
        pictures[case.panel] = by_stem[stem]
    extra = {}
    for case in CASES:  # the default box gets a picture where its topology differs
        d, p = default[case.panel], results[case.panel]
        if d.bodies != p.bodies or (d.thinnest == 0) != (p.thinnest == 0):
            extra[case.panel] = picture(case, d)
    verdict = verdicts(results, default)
    check_lines = checks(sorted(extra))

    lines = [
        "# Reproducing the seed paper's Section 4",
        "",
        "Generated by `python docs/reproduce.py`; do not edit by hand. "
        f"Machine: {platform.machine()}, {platform.python_implementation()} "
        f"{platform.python_version()}, numpy {np.__version__}; "
        f"{time.perf_counter() - started:.0f} s in all.",
        "",
        "Each case is one gap between two of the paper's slices (`sample_slices/`, the "
        "printed formulas on 64x64 pixels), reconstructed under `--preset paper`, the "
        "paper's parameters "
        "(dt 0.1, alpha 0.5, eps = 4h / (2 sqrt 2 atanh 0.9) with h = 1/64, tol 1e-12) on the "
        "whole slice, in the paper's z box of 64 planes, float64. Figure 2 does not state "
        "its s; it is run at s = 1 (the classic equation). Pictures: "
        "`fracrecon.preview` (orthographic, Lambert shading; red lines are the input "
        "slices' contours, drawn over the surface); the slices are `nh` cells apart, so the "
        "shapes have the paper's proportions.",
        "",
        "Columns: *bodies* is the number of connected pieces of the mesh; *volume* is the "
        "enclosed volume in cells^3 (a cell is h = 1/64 of the unit box); *iterations* and "
        "the test that stopped them; *thinnest* the inside cells of the thinnest plane "
        "/ those of the bottom slice (and of the top slice where they differ; 0: the "
        "reconstruction is cut); *jump* the most cells "
        "that flip between two neighbouring planes, in % of the slice (small for a smooth "
        "sweep; a copy of the nearest slice makes the whole change at one plane); "
        "*default box* the same case in fracrecon's "
        "default box. The verdicts follow from the numbers by the rules in "
        "`docs/reproduce.py` (`verdicts`).",
        "",
        "## Verdicts, case by case",
        "",
        "| figure | the paper says | this implementation gives (64-plane box) | verdict |",
        "| --- | --- | --- | --- |",
    ]
    for case in CASES:
        v, gives = verdict[case.panel]
        lines.append(f"| {case.panel} | {case.paper} | {gives} | **{v}** |")
    lines += ["", "In short:", "", *_summary(verdict, results), ""]
    figure_titles = {
        "2": "Figure 2: oblique cylinder, N_h = 10 and 14, s = 1",
        "3": "Figure 3: oblique cylinder, s = 0.25, 0.5, 1",
        "4": "Figure 4: straight cylinder, s = 0.25, 0.5, 1",
        "5": "Figure 5: two cylinders, s = 0.25, 0.5, 1",
        "6": "Figure 6: different top and bottom shapes, s = 1 and 0.5",
    }
    for number, title in figure_titles.items():
        lines += [
            f"## {title}",
            "",
            "| panel | picture | bodies | volume | iterations | thinnest | jump | default box: "
            "nz, bodies, thinnest | verdict |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for case in CASES:
            if not case.panel.startswith(number):
                continue
            res, d = results[case.panel], default[case.panel]
            img = f'<img src="{pictures[case.panel]}" width="240" alt="{case.panel}">'
            if case.panel in extra:
                img += f'<br><img src="{extra[case.panel]}" width="240" alt="default box">'
            same = d.bodies == res.bodies and (d.thinnest == 0) == (res.thinnest == 0)
            flag = "same topology" if same else "**differs**, second picture"
            lines.append(
                f"| {case.panel} | {img} | {_cell(res)} | {d.run.box}, {d.bodies}, "
                f"{d.thinnest} ({flag}) | {verdict[case.panel][0]} |"
            )
        lines.append("")
    lines += [
        "## What was checked where the results differ",
        "",
        *check_lines,
        "",
    ]
    REPORT.write_text("\n".join(lines))
    size = sum(p.stat().st_size for p in FIGURES.glob("*.png") if not p.name.startswith("usage_"))
    count = len(by_stem) + len(extra)
    print(f"wrote {REPORT} and {count} pictures ({size / 1e3:.0f} kB)")


if __name__ == "__main__":
    main()
