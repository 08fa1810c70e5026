"""The native HDF5 layout (.h5): everything a P2-P1 solver needs, documented in the README."""

from exporters.hdf5.native import FORMAT, read, write

__all__ = ["FORMAT", "read", "write"]
