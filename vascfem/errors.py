"""The one exception family of vascfem; the CLI maps each class to its exit code.

Every message says what was wrong, where (a point, a triangle, a cap), and what to try.
"""


class VascfemError(Exception):
    """Base class: anything vascfem refuses or fails to do."""

    exit_code = 1


class BadInputError(VascfemError):
    """The input (file, surface, option) is unusable as given. Exit code 2."""

    exit_code = 2


class MeshingError(VascfemError):
    """The geometry could not be meshed (a stage failed). Exit code 3."""

    exit_code = 3


class VerificationError(VascfemError):
    """The result failed verification (e.g. an invalid element). Exit code 4."""

    exit_code = 4
