"""The base floor: the services every stage shares, below the stages.

Atomic file output (`atomic`), one Gmsh session at a time (`gmsh_session`), resource guards and
time limits (`guards`), the one way to compile a numba kernel and the background warm-up of the
kernel cache (`jit`, `warmup`, `kernel_signatures`), and the node-order
permutations every writer uses (`node_order`). The top level of `vascfem` keeps the
pipeline, the model, the errors, the parameters, the reference elements, and the boundary
metadata a solver needs (`boundaries`, which reads the stages' results).
"""
