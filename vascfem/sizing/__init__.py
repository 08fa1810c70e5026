"""vascfem.sizing."""
