"""``python -m fracrecon``: the ``fracrecon`` command line, under that name."""

from .cli import main

if __name__ == "__main__":  # pragma: no cover - run as a module
    main(prog_name="fracrecon")
