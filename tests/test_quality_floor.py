"""The quality floor of issue 17 at default settings on a shared vessel: core tets with no dihedral
angle under 10°, every quadratic element with a scaled Jacobian (min det J / max det J) of at least
0.1, by our certified bounds and by Gmsh's own, on the mesh as written."""

import exporters

from vascfem.model import CORE_ID
from vascfem.pipeline import mesh_vessel
from vascfem.volume.measures import tet_dihedral_angles

from test_pipeline import gmsh_qualities


def test_default_mesh_meets_the_quality_floor(data_dir, tmp_path):
    model = mesh_vessel(data_dir / "abdominal_aorta.stl")
    volume_log = next(s for s in model.log if s.name == "volume").counts
    quadratic_log = next(s for s in model.log if s.name == "quadratic").counts
    assert volume_log["core_tet_min_dihedral_deg"] >= 10 and volume_log["core_tets_below_10deg"] == 0
    assert quadratic_log["min_scaled_jacobian_tetra10"] >= 0.1
    assert quadratic_log["min_scaled_jacobian_wedge18"] >= 0.1

    vol = model.volume
    tets = vol.block("tetra10")
    core = tets.data[tets.tags == CORE_ID, :4]
    assert tet_dihedral_angles(vol.points, core).min() >= 10
    path = tmp_path / "aorta.msh"
    exporters.write_model(path, model)
    qualities, _ = gmsh_qualities(path, "minDetJac", "maxDetJac")
    ratios = {e: q["minDetJac"] / q["maxDetJac"] for e, q in qualities.items()}
    assert set(ratios) == {"Tetrahedron 10", "Prism 18"}
    for name, ratio in ratios.items():
        assert ratio.min() >= 0.1, (name, ratio.min())
