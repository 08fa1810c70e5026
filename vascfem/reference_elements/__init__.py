"""Reference elements, one module per family: nodes, closed-form shape functions, and the
Bézier basis of the Jacobian determinant (tetra.py: tetra/tetra10, wedge.py: wedge/wedge18)."""
