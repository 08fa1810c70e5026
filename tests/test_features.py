"""Feature lines: sharp creases of T0 that cut the wall into patches are kept by the remesher (vertices on
them stay on T0's crease polyline), so the P2 wall follows the example vessel's aneurysm neck and
bifurcation crotch; smooth surfaces get none."""

import numpy as np
import pytest

from vascfem.app.example import ANEURYSM, build_example_vessel
from vascfem.geometry.features import dihedral_angles, feature_patches
from vascfem.geometry.projection import closest_on_segments
from vascfem.model import Surface
from vascfem.pipeline import mesh_vessel, run_pipeline
from vascfem.remesh.driver import CREASE_SCALE, remesh
from vascfem.surface.io import write_surface
from verification.boundary import boundary_faces
from verification.deviation import reference_to_wall


def cube(n: int = 4) -> Surface:
    """Return the closed, outward surface of the unit cube, an n × n grid of square pairs on each face."""
    points, triangles = [], []
    g = np.linspace(0.0, 1.0, n + 1)
    u, v = np.meshgrid(g, g, indexing="ij")
    k = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    quads = np.stack([k[:-1, :-1], k[1:, :-1], k[1:, 1:], k[:-1, 1:]], axis=-1).reshape(-1, 4)
    for axis in range(3):
        for side in (0.0, 1.0):
            face = np.zeros(((n + 1) ** 2, 3))
            face[:, axis] = side
            face[:, (axis + 1) % 3], face[:, (axis + 2) % 3] = u.ravel(), v.ravel()
            q = quads if side == 1.0 else quads[:, ::-1]
            base = sum(len(p) for p in points)
            triangles.append(base + np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]))
            points.append(face)
    p = np.concatenate(points)
    _, first, inverse = np.unique(np.round(p, 9), axis=0, return_index=True, return_inverse=True)
    return Surface(p[first], inverse.ravel()[np.concatenate(triangles)])


def test_a_cube_has_six_patches_and_a_rounded_one_none():
    box = cube()
    patches = feature_patches(box, 45.0)
    assert len(np.unique(patches.ids)) == 6 and patches.extra == 5
    assert patches.crease_edges == 12 * 4  # 12 cube edges of 4 grid edges each
    assert (patches.entity[patches.ids] == box.ids).all()
    assert feature_patches(box, 95.0).extra == 0  # 90° creases are below a 95° threshold
    assert feature_patches(box, 45.0, min_weight=3 * 4 * 4).extra == 0  # faces of 32 triangles: too light


def test_a_noisy_bump_cuts_no_patch():
    box = cube()
    _, _, angle = dihedral_angles(box.points, box.triangles)
    assert np.allclose(np.unique(np.round(angle)), [0.0, 90.0])
    top = np.flatnonzero((box.points[:, 2] == 1.0) & (np.abs(box.points[:, :2] - 0.5).max(axis=1) < 1e-9))
    box.points[top, 2] += 0.3  # one vertex of the top face raised: its fan of 6 triangles is sharp all round
    assert feature_patches(box, 30.0).extra > 5
    assert feature_patches(box, 30.0, min_weight=10).extra == 5  # the light bump is merged back


def test_scale_dihedral_in_blocks_equals_one_query(monkeypatch):
    """The ball queries run in blocks of edges (memory on staircase walls): any block size gives the
    angles of one query over all edges."""
    from vascfem.geometry import features

    box = cube(6)
    rng = np.random.default_rng(5)
    box.points += 0.01 * rng.standard_normal(box.points.shape)
    edges, pair, _ = dihedral_angles(box.points, box.triangles)
    scale = np.full(len(box.points), 0.3)
    whole = features.scale_dihedral(box, edges, pair, scale)
    monkeypatch.setattr(features, "BALL_BLOCK", 7)
    assert np.array_equal(features.scale_dihedral(box, edges, pair, scale), whole)
    _, _, angle = dihedral_angles(box.points, box.triangles)
    assert (whole[angle > 60] > 45).all()  # the cube's 12 × 6 crease edges still read sharp at that scale


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    path = tmp_path_factory.mktemp("example") / "example_vessel.stl"
    write_surface(path, build_example_vessel())
    return path


def _neck(points: np.ndarray, width: float = 0.6) -> np.ndarray:
    """Return a mask of the points within `width` of the neck (the aneurysm sphere meets the parent tube)."""
    centre, radius = np.asarray(ANEURYSM[0]), ANEURYSM[1]
    on_sphere = np.abs(np.linalg.norm(points - centre, axis=1) - radius) < width
    on_tube = np.abs(np.linalg.norm(points[:, :2], axis=1) - 2.0) < width
    return on_sphere & on_tube


def test_remeshed_vertices_on_the_neck_lie_on_the_crease(example):
    model = run_pipeline(example, until="sizing")
    t0 = model.capped
    patches = feature_patches(t0, 45.0, scale=CREASE_SCALE * model.sizing)
    surface, stats = remesh(t0, model.sizing)
    assert stats.feature_patches == patches.extra >= 2  # the neck and the crotch of the bifurcation
    assert stats.feature_edges == patches.crease_edges > 20
    # crease segments of T0: edges between two patches
    edges, pair, _ = dihedral_angles(t0.points, t0.triangles)
    crease = edges[patches.ids[pair[:, 0]] != patches.ids[pair[:, 1]]]
    # remeshed vertices at sharp edges of T (the crease as T has it) near the neck lie on T0's crease
    t_edges, t_pair, t_angle = dihedral_angles(surface.points, surface.triangles)
    sharp = np.unique(t_edges[(t_angle > 45.0) & (surface.ids[t_pair[:, 0]] == surface.ids[t_pair[:, 1]])])
    sharp = sharp[_neck(surface.points[sharp])]
    assert len(sharp) >= 10
    q = surface.points[sharp]
    a, b = t0.points[crease[:, 0]], t0.points[crease[:, 1]]
    on, _, _ = closest_on_segments(q, a, b, np.array([0, len(crease)]), np.zeros(len(q), dtype=np.int64))
    assert np.linalg.norm(on - q, axis=1).max() < 1e-9
    assert stats.share_f_le_1_2 >= 0.995 and stats.share_valence_6 >= 0.80  # the remeshing goals


@pytest.mark.slow
def test_the_p2_wall_follows_the_neck(example):
    """T0 → P2 wall distance at the neck ≤ 0.1 × the local edge with feature lines; over 0.3 × without."""
    worst = {}
    for angle in (45.0, 180.0):
        model = mesh_vessel(example, feature_angle=angle)
        wall = boundary_faces(model.volume).select("triangle6", 1)
        vertices, distance, facet = reference_to_wall(model.volume.points, wall, model.capped)
        x = model.volume.points[wall[facet, :3]]
        edge = np.linalg.norm(x - np.roll(x, -1, axis=1), axis=2).mean(axis=1)
        neck = _neck(model.capped.points[vertices])
        worst[angle] = (distance / edge)[neck].max()
        if angle == 45.0:
            assert (distance / edge).max() <= 0.1  # also at the crotch of the bifurcation
            s = model.remesh_stats
            assert s.share_f_le_1_2 >= 0.995 and s.share_valence_6 >= 0.80
    assert worst[45.0] <= 0.1 < 0.3 < worst[180.0]


def double_pyramid(n: int = 12, h: float = 0.5) -> Surface:
    """Return two square pyramids (apex ±h over [−1, 1]²) glued at their base: the base square is one
    crease loop of 127° between two patches, turning by 90° at its four corners; the faces meet at 37°."""
    g = np.linspace(-1.0, 1.0, n + 1)
    u, v = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    k = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = k[:-1, :-1].ravel(), k[1:, :-1].ravel(), k[1:, 1:].ravel(), k[:-1, 1:].ravel()
    along = (u[a] + u[c]) * (v[a] + v[c]) > 0  # split each quad along the ridge through its quadrant
    grid = np.concatenate([np.where(along[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1)),
                           np.where(along[:, None], np.stack([a, c, d], 1), np.stack([b, c, d], 1))])
    z = h * (1 - np.maximum(np.abs(u), np.abs(v)))
    p = np.concatenate([np.stack([u, v, z], 1), np.stack([u, v, -z], 1)])
    triangles = np.concatenate([grid, grid[:, ::-1] + len(u)])
    _, first, inverse = np.unique(np.round(p, 9), axis=0, return_index=True, return_inverse=True)
    return Surface(p[first], inverse.ravel()[triangles])


def test_crease_corners_stay_through_remeshing():
    """The corners of a feature line (where it turns by more than the feature angle, or patches meet)
    are vertices of the remeshed surface: a cube's 8 (three patches) and a double pyramid's 4 (two)."""
    square = [[x, y, 0.0] for x in (-1.0, 1.0) for y in (-1.0, 1.0)]
    box = [[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)]
    for surface, expected in ((cube(8), box), (double_pyramid(), square)):
        patches = feature_patches(surface, 45.0)
        corners = surface.points[patches.corners]
        assert np.array_equal(corners, np.array(expected))
        out, stats = remesh(surface, np.full(surface.n_points, 0.17))
        assert stats.feature_patches == patches.extra > 0
        distance = np.linalg.norm(out.points[:, None] - corners[None], axis=2).min(axis=0)
        assert distance.max() < 1e-12
        assert stats.max_f < 2


def lens(n: int = 96, rings: int = 24, sphere: float = 1.2) -> Surface:
    """Return two spherical caps (sphere radius `sphere`) glued at the unit circle of z = 0: a convex
    circular crease of 2·asin(1 / sphere) = 113° between two patches."""
    r = np.linspace(1.0, 0.0, rings + 1)[:-1]
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    rr, tt = (a.ravel() for a in np.meshgrid(r, t, indexing="ij"))
    z = np.sqrt(sphere**2 - rr**2) - np.sqrt(sphere**2 - 1.0)
    ring = np.arange(rings * n).reshape(rings, n)
    nxt = np.roll(ring, -1, axis=1)
    a, b, c, d = ring[:-1].ravel(), nxt[:-1].ravel(), nxt[1:].ravel(), ring[1:].ravel()
    top = len(rr)  # the apex
    cap = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1),
                          np.stack([ring[-1], nxt[-1], np.full(n, top)], 1)])
    half = np.r_[np.stack([rr * np.cos(tt), rr * np.sin(tt), z], 1), [[0.0, 0.0, sphere - np.sqrt(sphere**2 - 1)]]]
    m = len(half)
    points = np.r_[half, half * [1, 1, -1]]
    triangles = np.concatenate([cap, cap[:, ::-1] + m])
    _, first, inverse = np.unique(np.round(points, 9), axis=0, return_index=True, return_inverse=True)
    return Surface(points[first], inverse.ravel()[triangles])


def test_quadratic_nodes_of_crease_edges_lie_on_the_crease():
    """On a lens (a convex circular crease), the node of each wall edge along the crease lies on T0's
    crease polyline (to 1e-9) with the feature lines passed to the quadratic upgrade; projected onto
    the wall instead, it lands on one of the two caps, off the line."""
    from vascfem.highorder.quadratic import upgrade_to_quadratic
    from vascfem.remesh.driver import reference_patches
    from vascfem.volume.build import build_volume

    t0 = lens()
    size = np.full(t0.n_points, 0.2)
    patches = reference_patches(t0, size, 45.0)
    assert patches.extra == 1 and len(patches.corners) == 0
    surface, _ = remesh(t0, size, patches=patches)
    linear, _ = build_volume(surface, boundary_layer=1)
    edges, pair, _ = dihedral_angles(t0.points, t0.triangles)
    crease = edges[patches.ids[pair[:, 0]] != patches.ids[pair[:, 1]]]
    a, b = t0.points[crease[:, 0]], t0.points[crease[:, 1]]

    def off_line(q):
        on, _, _ = closest_on_segments(np.ascontiguousarray(q), a, b, np.array([0, len(crease)]),
                                       np.zeros(len(q), dtype=np.int64))
        return np.linalg.norm(on - q, axis=1)

    worst = {}
    for features in (patches, None):
        quad, _ = upgrade_to_quadratic(linear, t0, features=features)
        wall = boundary_faces(quad).select("triangle6", 1)
        e = np.unique(np.concatenate([wall[:, [0, 1, 3]], wall[:, [1, 2, 4]], wall[:, [2, 0, 5]]]), axis=0)
        x = quad.points
        along = (off_line(x[e[:, 0]]) < 1e-9) & (off_line(x[e[:, 1]]) < 1e-9)
        along &= off_line(0.5 * (x[e[:, 0]] + x[e[:, 1]])) < 0.1 * np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)
        assert along.sum() >= 2 * np.pi / 0.2 / 1.4  # the crease's edges, each seen from both facets
        worst[features is None] = off_line(x[e[along, 2]]).max()
    assert worst[False] < 1e-9 < 1e-4 < worst[True]
