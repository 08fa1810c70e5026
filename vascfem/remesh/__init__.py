"""vascfem.remesh."""
