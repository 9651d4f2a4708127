"""fracrecon: closed 3D surfaces from slice stacks with a fractional Cahn-Hilliard equation.

Quick start::

    from fracrecon import read_stack, reconstruct, segment_to_mask_stack, write_mesh

    stack = read_stack(["ct_series_dir"])          # DICOM folder, NIfTI file or image files
    masks, seg = segment_to_mask_stack(stack)      # Otsu masks, one byte a pixel
    rec = reconstruct(masks)                       # one spectral solve per gap
    write_mesh(rec.to_mesh(), "out.stl")           # the surface in world mm

The command line ``fracrecon run`` does the same through :func:`fracrecon.job.run_job`
(outputs checked first, written all or none, a report); see ``fracrecon run --help``.
"""

import importlib

__version__ = "0.1.0"

#: Public names and the module each comes from. They are imported on first use
#: (PEP 562), so ``import fracrecon.solver`` (as a gap worker process does) does not
#: load trimesh, scikit-image and the readers: about 45 MiB and 0.4 s less per worker.
_EXPORTS = {
    "FracreconError": "errors",
    "InputError": "errors",
    "OutputError": "errors",
    "ParameterError": "errors",
    "SegmentationError": "errors",
    "SolverError": "errors",
    "SliceStack": "stack",
    "read_stack": "io",
    "write_volume": "io",
    "Segmentation": "segment",
    "segment": "segment",
    "segment_to_mask_stack": "segment",
    "SolverParameters": "solver",
    "GapReport": "solver",
    "solve_gap": "solver",
    "Reconstruction": "pipeline",
    "reconstruct": "pipeline",
    "MeshSummary": "mesh",
    "phase_to_mesh": "mesh",
    "summarize": "mesh",
    "write_mesh": "mesh",
    "load_mesh": "mesh",
    "Job": "job",
    "Outputs": "job",
    "run_job": "job",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'fracrecon' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
