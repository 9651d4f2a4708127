"""What every JSON report of fracrecon starts with: its schema version and the program's.

``schema`` counts changes that break a reader of the reports (a key renamed, removed or
given another meaning); adding a key does not change it. The keys of each report are
listed in docs/usage.md ("JSON reports").
"""

from __future__ import annotations

__all__ = ["SCHEMA", "report_header"]

#: The version of the JSON reports' layout. 2: a run's mesh ``bounds`` are in the frame
#: the mesh is written in (``space``, LPS by default), no longer the input's ``frame``.
SCHEMA = 2


def report_header(kind: str) -> dict:
    """``{"schema", "kind", "fracrecon"}``: the first keys of a report of ``kind`` (the
    command that wrote it: ``run``, ``batch``, ``evaluate``, ``compare``)."""
    from . import __version__

    return {"schema": SCHEMA, "kind": kind, "fracrecon": __version__}
