"""The layout docs/architecture.md describes, checked on the source.

One job path (``run``, ``preview`` and ``batch`` go through :mod:`fracrecon.job`), a thin
command line, meshing of a reconstruction in one place, and functions short enough to
read. These are read off the source with :mod:`ast`, so a change that breaks the layout
fails here with the place named.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "fracrecon"
MODULES = sorted(PACKAGE.rglob("*.py"))


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def _calls(node: ast.AST) -> set[str]:
    """Names of the functions called anywhere under ``node`` (``f(...)`` and ``m.f(...)``)."""
    names = set()
    for call in ast.walk(node):
        if isinstance(call, ast.Call):
            func = call.func
            if isinstance(func, ast.Name):
                names.add(func.id)
            elif isinstance(func, ast.Attribute):
                names.add(func.attr)
    return names


def _function(tree: ast.Module, name: str) -> ast.FunctionDef:
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and node.name == name:
            return node
    raise AssertionError(f"no function {name}")


def test_no_function_is_longer_than_100_lines():
    long = []
    for path in MODULES:
        for node in ast.walk(_tree(path)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > 100:
                    long.append(f"{path.relative_to(PACKAGE)}:{node.lineno} {node.name} {length}")
    assert not long, long


def test_the_command_line_is_thin():
    cli = PACKAGE / "cli.py"
    assert len(cli.read_text().splitlines()) <= 700
    called = _calls(_tree(cli))
    # no numerics, meshing or writing of results in the click layer
    for name in ("reconstruct", "phase_to_mesh", "write_mesh", "write_volume", "segment"):
        assert name not in called, name


@pytest.mark.parametrize(("command", "entry"), [("run", "run_job"), ("preview", "run_job")])
def test_run_and_preview_go_through_the_job_module(command, entry):
    body = _function(_tree(PACKAGE / "cli.py"), command)
    calls = [
        c
        for c in ast.walk(body)
        if isinstance(c, ast.Call) and isinstance(c.func, ast.Name) and c.func.id == entry
    ]
    assert len(calls) == 1  # one call site


def test_batch_goes_through_the_job_module():
    tree = _tree(PACKAGE / "batch.py")
    called = _calls(tree)
    assert {"solve_job", "finish_job"} <= called
    assert not {"reconstruct", "phase_to_mesh", "write_mesh", "write_volume"} & called


def test_a_reconstruction_is_meshed_in_at_most_two_modules_besides_mesh():
    users = [
        path.relative_to(PACKAGE).as_posix()
        for path in MODULES
        if path.name != "mesh.py" and "phase_to_mesh" in _calls(_tree(path))
    ]
    assert len(users) <= 2, users
