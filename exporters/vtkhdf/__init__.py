"""VTKHDF unstructured grid (.vtkhdf): VTK's HDF5 layout, written with h5py, read with vtkHDFReader."""

from exporters.vtkhdf.vtkhdf import read, write

__all__ = ["read", "write"]
