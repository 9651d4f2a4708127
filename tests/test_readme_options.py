"""The README's options table of `fracrecon run` against the command itself."""

from __future__ import annotations

import re
from pathlib import Path

import click

from fracrecon.cli import run

README = Path(__file__).resolve().parent.parent / "README.md"


def _table() -> list[tuple[list[str], str]]:
    """(option names, default cell) of every row of the README's run options table."""
    text = README.read_text(encoding="utf-8")
    section = text.split("### Options of `fracrecon run`", 1)[1].split("\n\n", 2)[1]
    rows = []
    for line in section.splitlines()[2:]:
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
        names = re.findall(r"(?<![\w-])(--?[a-z][a-z0-9-]*)", cells[0])
        rows.append((names, cells[1]))
    return rows


def _options() -> dict[str, click.Option]:
    named = {}
    for param in run.params:
        if isinstance(param, click.Option):
            for name in (*param.opts, *param.secondary_opts):
                named[name] = param
    return named


def test_every_option_of_run_has_a_row_and_every_row_is_an_option():
    rows = _table()
    in_readme = {name for names, _ in rows for name in names}
    options = _options()
    hidden = {"--help"}
    assert set(options) - in_readme - hidden == set(), "options missing from the README"
    assert in_readme - set(options) == set(), "README rows naming no option of run"


def test_the_readme_defaults_are_the_commands():
    """A row of one option whose default cell is a plain value (a number, or a
    backquoted word) states click's default."""
    options = _options()
    checked = 0
    for names, cell in _table():
        params = {options[n].name for n in names}
        value = re.fullmatch(r"([0-9.]+)|`([A-Za-z0-9.]+)`", cell)
        if len(params) != 1 or value is None:
            continue
        option = options[names[0]]
        if option.required:
            continue
        default = option.default
        if value.group(1) is not None:
            assert float(value.group(1)) == default, names
        else:
            assert value.group(2) == str(default), names
        checked += 1
    assert checked >= 10
