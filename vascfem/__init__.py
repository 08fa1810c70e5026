"""vascfem: quadratic, certified finite element meshes of blood vessels from lumen surfaces."""

from .errors import BadInputError, MeshingError, VascfemError, VerificationError
from .model import MeshModel, Surface, VolumeMesh

__version__ = "0.1.0"

__all__ = [
    "BadInputError",
    "MeshingError",
    "MeshModel",
    "Surface",
    "VascfemError",
    "VerificationError",
    "VolumeMesh",
]
