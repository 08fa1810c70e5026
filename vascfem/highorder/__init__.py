"""The quadratic upgrade (tet10 + wedge18, wall nodes on T0) and the Bézier engine that certifies det J > 0; reference elements."""
