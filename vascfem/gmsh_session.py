"""A Gmsh API session that leaves the caller's Gmsh state as it found it."""

from __future__ import annotations

from contextlib import contextmanager

import gmsh


@contextmanager
def gmsh_model(name: str):
    """Yield with a fresh current Gmsh model `name`; remove it (and finalize Gmsh if we started it)."""
    started = not gmsh.isInitialized()
    if started:
        gmsh.initialize(["-noenv"], readConfigFiles=False)
    previous = gmsh.model.getCurrent() if not started else None
    terminal = gmsh.option.getNumber("General.Terminal")
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.model.add(name)
    try:
        yield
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
