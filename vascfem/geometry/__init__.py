"""vascfem.geometry."""
