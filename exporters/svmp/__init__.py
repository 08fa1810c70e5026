"""svMultiPhysics (SimVascular) mesh-complete folder: volume .vtu and one file per face, with GlobalNodeID/GlobalElementID."""

from exporters.svmp.mesh_complete import write

__all__ = ["write"]
