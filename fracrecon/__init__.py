"""fracrecon: 3D surfaces from slice stacks with a fractional Cahn-Hilliard equation."""

__version__ = "0.1.0"
