"""XDMF 3 + HDF5: the FEniCS profile (DOLFINx-ready, all tetrahedra) and the hybrid profile (Mixed)."""

from exporters.xdmf.xdmf import LAYOUTS, PROFILES, facets_path, read, write

__all__ = ["LAYOUTS", "PROFILES", "facets_path", "read", "write"]
