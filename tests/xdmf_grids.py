"""Test helper: meshio reads one XDMF grid per file, so give it each Grid of our .xdmf alone."""

import xml.etree.ElementTree as ET
from pathlib import Path

import meshio


def meshio_grids(path: Path, folder: Path) -> dict:
    """Return {grid name: meshio.Mesh} for each Grid of the .xdmf at `path` (copies go to `folder`)."""
    root = ET.parse(path).getroot()
    out = {}
    for grid in root.find("Domain").findall("Grid"):
        doc = ET.Element("Xdmf", Version="3.0")
        ET.SubElement(doc, "Domain").append(grid)
        single = Path(path).parent / f"{grid.get('Name')}.xdmf"
        ET.ElementTree(doc).write(single)
        out[grid.get("Name")] = meshio.read(single)
    return out
