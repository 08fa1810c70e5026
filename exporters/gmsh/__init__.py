"""Gmsh MSH 4.1 (ASCII or binary): written from the arrays with physical groups and names, read back through the Gmsh API."""

from exporters.gmsh.msh import read, write

__all__ = ["read", "write"]
