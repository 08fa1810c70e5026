"""vascfem.highorder."""
