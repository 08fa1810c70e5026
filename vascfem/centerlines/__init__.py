"""vascfem.centerlines."""
