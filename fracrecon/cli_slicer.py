"""The 3D Slicer CLI modules' executables: ``fracrecon-slicer-surface`` and
``fracrecon-slicer-fill`` (console scripts; docs/slicer.md).

A thin click layer over :mod:`fracrecon.slicer`: ``--xml`` prints the module's
description; otherwise the flags it declares are parsed (a bad value: exit code 2) and
the call runs as the ``fracrecon`` command it stands for (:func:`fracrecon.slicer.command_args`),
through :func:`fracrecon.cli.main` itself: the same checks, one line on stderr and exit
code 1 for a bad input, and outputs written whole or not at all.
"""

from __future__ import annotations

import click

from .slicer import FILL, SURFACE, Module, Parameter, command_args, description_xml

_TYPES = {"integer": click.INT, "double": click.FLOAT, "string": click.STRING}


def _key(p: Parameter) -> str:
    """The click name of ``p`` (click lower-cases an argument's: ``inputVolume``)."""
    return p.name.lower()


def _click_parameter(p: Parameter) -> click.Parameter:
    """``p`` as Slicer passes it: a file by position, a value by ``--name``."""
    if p.index is not None:
        return click.Argument([_key(p)], type=click.Path(), metavar=p.name)
    if p.tag == "boolean":
        return click.Option([f"--{p.longflag}", _key(p)], is_flag=True, help=p.description)
    if p.tag == "string-enumeration":
        kind = click.Choice(p.elements)
    else:
        kind = _TYPES[p.tag]
    return click.Option(
        [f"--{p.longflag}", _key(p)], type=kind, default=p.default, show_default=True,
        help=p.description,
    )  # fmt: skip


def _print_xml(module: Module):
    def callback(ctx: click.Context, _param, value: bool) -> None:
        if value and not ctx.resilient_parsing:
            click.echo(description_xml(module), nl=False)
            ctx.exit()

    return callback


def make_command(module: Module) -> click.Command:
    """The click command of ``module``'s executable."""

    def run(**values) -> None:
        from .cli import main as fracrecon  # the one command path, with its error handling

        given = {p.name: values[_key(p)] for p in module.parameters}
        fracrecon(command_args(module, given), prog_name="fracrecon")

    xml = click.Option(
        ["--xml"], is_flag=True, is_eager=True, expose_value=False,
        callback=_print_xml(module), help="Print the Slicer module description and exit.",
    )  # fmt: skip
    return click.Command(
        module.executable,
        callback=run,
        params=[xml, *(_click_parameter(p) for p in module.parameters)],
        help=f"{module.title}: {module.description}",
        context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
    )


surface_main = make_command(SURFACE)
fill_main = make_command(FILL)
