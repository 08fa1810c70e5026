"""vascfem: quadratic, certified finite element meshes of blood vessels from lumen surfaces."""

from vascfem.errors import BadInputError, MeshingError, VascfemError, VerificationError
from vascfem.model import MeshModel, Surface, VolumeMesh
from vascfem.pipeline import MeshOptions, load_model, mesh_vessel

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
