"""vascfem.surface."""
