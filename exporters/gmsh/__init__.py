"""Gmsh MSH 4.1 (ASCII or binary) through the Gmsh API: write with physical groups and names, read back."""

from exporters.gmsh.msh import read, write

__all__ = ["read", "write"]
