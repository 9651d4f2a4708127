"""Named sets of option values: the defaults a run gets, and the seed paper's scheme.

Both are keyed by the command-line options' parameter names (``cell_size`` is
:class:`~fracrecon.solver.SolverParameters`' ``cell``), so the CLI declares its defaults
from :data:`DEFAULTS` and ``--preset`` applies :data:`PRESETS`, and a script builds the
same settings with :func:`solver_values`.

- :data:`DEFAULTS`: chosen by docs/surface-study.md (the mesh against the true surface of
  eight shapes at 2, 4 and 8 mm gaps) and on the MNI tissue maps (docs/fill.md): cells
  cubic in mm, a three-quarter-cell interface at s = 0.5, the aligned signed-distance
  start through four slices and slice planes, a flow of time 1 from it (not the steady
  state), the start kept where the shape ends, the solved planes meshed as signed
  distances, 150 Taubin passes, a float32 solve. docs/method.md says why each.
- ``paper``: Section 4 of the seed paper: cell 1/64, nh 10, its eps, the linear start,
  hard +1/-1 slice planes, the flow in every gap to the steady state, the phase meshed as it is, no
  smoothing, the plain iteration, float64.
"""

from __future__ import annotations

from .solver import PAPER_CELL

__all__ = ["DEFAULTS", "MESH_OPTIONS", "PRESETS", "solver_values"]

#: The options of the meshing, not of the solve: Taubin passes, and the field meshed
#: (:data:`fracrecon.redistance.MESH_FIELDS`).
MESH_OPTIONS = ("smooth", "mesh_field", "min_volume")

#: What ``fracrecon run`` does with no solver flags (``nh``: ``"auto"``, cubic cells).
DEFAULTS = {
    "s": 0.5,
    "nh": "auto",
    "interface": 0.75,
    "init": "auto",
    "start_slices": 4,
    "flow_time": 1.0,
    "slice_profile": "sdf",
    "ends": "start",
    "smooth": 150,
    "min_volume": 0.0,
    "mesh_field": "anchored",
    "iteration": "plain",
    "dtype": "float32",
}

#: ``--preset NAME``: values for the options not given on the command line.
PRESETS = {
    "paper": {
        "nh": 10,
        "eps": None,
        "cell_size": PAPER_CELL,
        "init": "linear",
        "start_slices": 2,
        "flow_time": None,
        "slice_profile": "hard",
        "ends": "flow",
        "smooth": 0,
        "min_volume": 0.0,
        "mesh_field": "phase",
        "interface": None,
        "iteration": "plain",
        "dtype": "float64",
    },
}


def solver_values(options: dict, nh: int) -> dict:
    """The :class:`~fracrecon.solver.SolverParameters` keywords of a set of options, with
    ``nh`` (for ``"auto"``: the caller's cubic steps) and without the mesh's options
    (:data:`MESH_OPTIONS`)."""
    names = {"cell_size": "cell"}
    values = {names.get(k, k): v for k, v in options.items() if k not in MESH_OPTIONS}
    values["nh"] = nh if values.get("nh", "auto") == "auto" else values["nh"]
    return values
