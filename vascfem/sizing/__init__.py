"""The sizing field: a target edge length at every point of T0 from the tube function, bounds and gradation."""
