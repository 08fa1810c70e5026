"""A Gmsh API session that leaves the caller's Gmsh state as it found it (one home for every user of
Gmsh: the cap mesher, the example vessel, the .msh reader and writer, the test tube)."""

from __future__ import annotations

from contextlib import contextmanager

import gmsh


@contextmanager
def gmsh_model(name: str):
    """Yield the gmsh module with a fresh current model `name`, silent; on exit (also after an
    exception) remove the model and finalize Gmsh if we started it, else make the caller's model current.

    Gmsh is started without reading config files or the environment and without its SIGINT handler
    (`interruptible=False`: Ctrl-C and Dask's workers keep Python's own).
    """
    started = not gmsh.isInitialized()
    if started:
        gmsh.initialize(["-noenv"], readConfigFiles=False, interruptible=False)
    previous = None if started else gmsh.model.getCurrent()
    terminal = gmsh.option.getNumber("General.Terminal")
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.model.add(name)
    try:
        yield gmsh
    finally:
        gmsh.model.remove()
        gmsh.option.setNumber("General.Terminal", terminal)
        if started:
            gmsh.finalize()
        elif previous:
            gmsh.model.setCurrent(previous)


@contextmanager
def gmsh_options(**values: float):
    """Set Gmsh number options (name with dots as keys, e.g. {"Mesh.Binary": 1}) and restore them."""
    old = {name: gmsh.option.getNumber(name) for name in values}
    for name, value in values.items():
        gmsh.option.setNumber(name, value)
    try:
        yield
    finally:
        for name, value in old.items():
            gmsh.option.setNumber(name, value)
