"""docs/figures/start-*.png: the start ``--init auto`` takes, against the aligned start,
drawn as ``fracrecon preview`` draws them.

Run from the repository root::

    python docs/make_start_figures.py

Two code-made cases of issue 23, written as NIfTI stacks of their kept slices only
(1 mm pixels, the kept slices K mm apart) and previewed with the command's defaults
(``--init auto``) and with ``--init aligned``:

- the rib cage of ``tools/parts_probe.py`` (12 curved tubes 4-8 mm thick) kept every
  10th slice, where ``auto`` takes the per-part start;
- the vessel tree of ``fracrecon.phantoms`` (branches that end between slices) kept
  every 4th slice, where ``auto`` takes the per-part start on the bodies tie-break.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import nibabel as nib
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "docs"))
sys.path.insert(0, str(ROOT / "tools"))

from make_surface_study import SPACING, kept_stack  # noqa: E402
from parts_probe import rib_cage  # noqa: E402

from fracrecon.phantoms import make_phantom  # noqa: E402

FIGURES = ROOT / "docs" / "figures"


def cases() -> dict[str, tuple[np.ndarray, int]]:
    """name -> ((Z, Y, X) uint8 kept slices, their spacing in mm)."""
    ribs = rib_cage().astype(np.uint8)
    tree, _ = kept_stack(make_phantom("vessel_tree", spacing=SPACING, slice_spacing=1.0), 4)
    return {"ribs": (ribs[::10], 10), "vessel-tree": ((tree.images > 0).astype(np.uint8), 4)}


def main() -> None:
    FIGURES.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name, (slices, gap) in cases().items():
            path = Path(tmp) / f"{name}.nii.gz"
            affine = np.diag([1.0, 1.0, float(gap), 1.0])
            nib.save(nib.Nifti1Image(slices.transpose(2, 1, 0), affine), path)
            for init in ("auto", "aligned"):
                out = FIGURES / f"start-{name}-{init}.png"
                size = ["--width", "560", "--height", "420"]
                command = [sys.executable, "-m", "fracrecon", "preview", str(path)]
                command += ["-o", str(out), "--init", init, *size]
                done = subprocess.run(command, capture_output=True, text=True, check=True)
                print(done.stdout.strip() or done.stderr.strip().splitlines()[-1])


if __name__ == "__main__":
    main()
