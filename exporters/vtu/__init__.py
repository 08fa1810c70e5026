"""VTK XML unstructured grid (.vtu) with CellEntityIds, written and read with the `vtk` package."""

from exporters.vtu.vtu import read, write

__all__ = ["read", "write"]
