"""Run the worked examples of docs/usage.md and save their pictures as docs/figures/usage_*.png.

Run from the repository root (needs matplotlib: ``pip install '.[plot]'``)::

    python docs/make_usage_figures.py         # about a minute and a half on two cores

Each example's commands are run as written in docs/usage.md (the script stops if one
is not found there verbatim), with ``fracrecon`` and ``python`` of this interpreter,
in a temporary folder that links ``sample_slices/`` and ``docs/``. The previews they
write are copied here with a 64-colour palette; the batch loop's pictures become one
contact sheet. The commands' own output is printed, to refresh the excerpts in
docs/usage.md by hand.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fracrecon.solver import SolverParameters  # noqa: E402

FIGURES = ROOT / "docs" / "figures"
USAGE = ROOT / "docs" / "usage.md"

EXAMPLES = {
    "png_pair": [
        "fracrecon run sample_slices/fig6c_bottom.png sample_slices/fig6c_top.png "
        "-o branch.stl --preview branch.png",
        "fracrecon run sample_slices/fig6c_bottom.png sample_slices/fig6c_top.png --s 1 "
        "-o branch_s1.stl --preview branch_s1.png",
    ],
    "ct": [
        "python docs/make_example_data.py ct ct_series/",
        "fracrecon run ct_series/ --threshold 200 -o bone.stl --volume bone.nii.gz "
        "--json bone.json --preview bone.png",
        "fracrecon preview bone.stl -o bone_front.png --elev 0 --azim -90",
    ],
    "labels": [
        "python docs/make_example_data.py labels organs.nii.gz",
        "fracrecon run organs.nii.gz --label each -o organ.stl --preview organ.png",
    ],
    "batch": ["bash docs/batch_example.sh batch_out"],
}

#: picture(s) written by the examples -> the figure they become
PICTURES = {
    "usage_png_pair.png": ["branch.png", "branch_s1.png"],
    "usage_ct.png": ["bone.png", "bone_front.png"],
    "usage_labels.png": ["organ_label-1.png", "organ_label-2.png"],
}


def _palette(image, path: Path) -> None:
    from PIL import Image

    image.convert("RGB").quantize(colors=64, method=Image.Quantize.MEDIANCUT).save(
        path, optimize=True
    )


def _side_by_side(paths: list[Path], out: Path, *, height: int = 360) -> None:
    """Pictures scaled to one height and put in a row."""
    from PIL import Image

    images = []
    for p in paths:
        with Image.open(p) as im:
            im = im.convert("RGB")
            images.append(im.resize((round(im.width * height / im.height), height)))
    sheet = Image.new("RGB", (sum(im.width for im in images), height), "white")
    x = 0
    for im in images:
        sheet.paste(im, (x, 0))
        x += im.width
    _palette(sheet, out)


def _contact_sheet(folder: Path, out: Path, *, tile: tuple[int, int] = (192, 144)) -> None:
    """The batch loop's pictures: one column per case, s = 1 above s = 0.5, with labels."""
    from PIL import Image, ImageDraw

    cases = sorted({p.name.rsplit("_s", 1)[0] for p in folder.glob("*_s*.png")})
    sheet = Image.new("RGB", (tile[0] * len(cases), tile[1] * 2), "white")
    draw = ImageDraw.Draw(sheet)
    for col, case in enumerate(cases):
        for row, s in enumerate(("1", "0.5")):
            with Image.open(folder / f"{case}_s{s}.png") as im:
                sheet.paste(im.convert("RGB").resize(tile), (col * tile[0], row * tile[1]))
            draw.text((col * tile[0] + 4, row * tile[1] + 2), f"{case} (s = {s})", fill="black")
    _palette(sheet, out)


#: The default fractional order docs/usage.md describes.
DOCUMENTED_DEFAULT_S = 0.5


def main() -> None:
    if SolverParameters().s != DOCUMENTED_DEFAULT_S:
        sys.exit(
            f"docs/usage.md describes the default s = {DOCUMENTED_DEFAULT_S}, but it is now "
            f"{SolverParameters().s}: update the text, then DOCUMENTED_DEFAULT_S"
        )
    text = USAGE.read_text()
    missing = [cmd for cmds in EXAMPLES.values() for cmd in cmds if cmd not in text]
    if missing:
        sys.exit("not in docs/usage.md verbatim:\n  " + "\n  ".join(missing))
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    FIGURES.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="fracrecon-usage-") as tmp:
        work = Path(tmp)
        (work / "sample_slices").symlink_to(ROOT / "sample_slices")
        (work / "docs").symlink_to(ROOT / "docs")
        for commands in EXAMPLES.values():
            for cmd in commands:
                print(f"$ {cmd}", flush=True)
                subprocess.run(["bash", "-c", cmd], cwd=work, env=env, check=True)
        for figure, sources in PICTURES.items():
            _side_by_side([work / s for s in sources], FIGURES / figure)
        _contact_sheet(work / "batch_out", FIGURES / "usage_batch.png")
    sizes = {p.name: p.stat().st_size for p in FIGURES.glob("usage_*.png")}
    for name, size in sorted(sizes.items()):
        print(f"wrote docs/figures/{name} ({size / 1e3:.0f} kB)")


if __name__ == "__main__":
    main()
