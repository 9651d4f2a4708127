"""fracrecon: closed 3D surfaces from slice stacks with a fractional Cahn-Hilliard equation.

Quick start::

    from fracrecon import read_stack, reconstruct, phase_to_mesh, write_mesh

    stack = read_stack(["ct_series_dir"])          # DICOM folder, NIfTI file or image files
    rec = reconstruct(stack)                       # Otsu masks, one spectral solve per gap
    mesh = phase_to_mesh(rec.phase, rec.plane_positions, stack)
    write_mesh(mesh, "out.stl")

The command line ``fracrecon run`` does the same; see ``fracrecon run --help``.
"""

from .errors import (
    FracreconError,
    InputError,
    OutputError,
    ParameterError,
    SegmentationError,
    SolverError,
)
from .io import read_stack, write_volume
from .mesh import MeshSummary, phase_to_mesh, summarize, write_mesh
from .pipeline import Reconstruction, reconstruct
from .segment import Segmentation, segment
from .solver import GapReport, SolverParameters, solve_gap
from .stack import SliceStack

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "FracreconError",
    "InputError",
    "OutputError",
    "ParameterError",
    "SegmentationError",
    "SolverError",
    "SliceStack",
    "read_stack",
    "write_volume",
    "Segmentation",
    "segment",
    "SolverParameters",
    "GapReport",
    "solve_gap",
    "Reconstruction",
    "reconstruct",
    "MeshSummary",
    "phase_to_mesh",
    "summarize",
    "write_mesh",
]
