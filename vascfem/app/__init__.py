"""vascfem.app."""
