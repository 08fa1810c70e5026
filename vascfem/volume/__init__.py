"""vascfem.volume."""
