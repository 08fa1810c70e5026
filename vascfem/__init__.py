"""vascfem: quadratic, certified finite element meshes of blood vessels from lumen surfaces.

The pipeline's names are imported on first use (PEP 562), so that a child process running one
module (`python -m vascfem.volume.tetgen_child`) does not import every stage: measured 1.4 s CPU,
7-10 s wall on a loaded 2-core machine, per core-mesher run.
"""

from vascfem.errors import BadInputError, MeshingError, VascfemError, VerificationError
from vascfem.model import MeshModel, Surface, VolumeMesh

_PIPELINE = ("MeshOptions", "load_model", "mesh_vessel")

__version__ = "0.1.0"

__all__ = [
    "BadInputError",
    "MeshingError",
    "MeshModel",
    "MeshOptions",
    "Surface",
    "VascfemError",
    "VerificationError",
    "VolumeMesh",
    "load_model",
    "mesh_vessel",
]


def __getattr__(name: str):
    """Return a pipeline name (imported on first use)."""
    if name in _PIPELINE:
        from vascfem import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module 'vascfem' has no attribute {name!r}")
