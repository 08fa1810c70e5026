"""XDMF 3 + HDF5: the FEniCS profile (DOLFINx-ready, all tetrahedra) and the hybrid profile (Mixed)."""

from exporters.xdmf.xdmf import PROFILES, read, write

__all__ = ["PROFILES", "read", "write"]
