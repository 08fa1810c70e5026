"""Centerlines with their maximal inscribed sphere radius: computed from the capped surface or read from a file, and the tube function."""
