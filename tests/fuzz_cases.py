"""Corrupted vessel surfaces for the fuzz tests (tests/test_fuzz.py) and the long run
(benchmarks/fuzz.py): the shared real surfaces with defects, odd coordinates and broken files, and
one runner that says whether vascfem ended the case cleanly.

A case is a dict: base model, a list of (corruption, parameter) applied in order, a file format and
a file-level mutation. `run_case` writes it, runs the CLI in this process with file descriptors 1
and 2 captured (so C libraries' output counts too) and returns the outcome with every violation of
the rule: exit 0 with a readable mesh and warnings naming the repairs, or exit 2/3 with one error
line, no traceback, nothing left in the output folder.
"""

from __future__ import annotations

import contextlib
import gzip
import json
import os
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np

from vascfem.geometry.topology import edge_valence, triangle_adjacency, unique_edges
from vascfem.model import Surface
from vascfem.surface.io import read_surface, write_surface

BASES = {"abdominal_aorta": ("abdominal_aorta.stl", 1.0), "carotid": ("carotid_bifurcation.stl", 1000.0),
         "ica_tube": ("ica_tube.stl", 1.0), "aneurysm": ("cerebral_aneurysm.stl", 1000.0)}
"""Base model -> (file in the shared data, the --scale that puts it in millimetres)."""

REPAIRED = {"hole", "missing", "flip_patch", "duplicate", "reverse_duplicate", "fin", "debris"}
"""Corruptions that a successful run must name in a warning."""

CORRUPTIONS = ["hole", "missing", "noise", "flip_patch", "duplicate", "reverse_duplicate", "fin", "debris",
               "overlap_copy", "nan", "inf", "huge", "tiny", "far", "metres", "collinear"]
FORMATS = ["stl_binary", "stl_ascii", "obj_quads", "ply", "vtp", "vtu"]
MUTATIONS = ["none", "truncate", "gzip", "mislabel", "flip_bytes", "malformed_xml"]


MESH_OPTIONS = ["--rel", "0.8", "--boundary-layer", "0", "--order", "1"]
"""Coarse and linear: a fuzz mesh run takes about 2 s on the aorta."""


def case_from_seed(seed: int, kind: str) -> dict:
    """Return fuzz case number `seed` of a kind: "check" (1-3 corruptions of any base model, `vascfem
    info`), "file" (formats and broken files of the aorta, `info`) or "mesh" (0-2 corruptions of the
    aorta, a coarse linear `vascfem mesh`)."""
    rng = np.random.default_rng([seed, ["check", "file", "mesh"].index(kind)])
    n = {"check": rng.integers(1, 4), "file": rng.integers(0, 2), "mesh": rng.integers(0, 3)}[kind]
    corruptions = [(str(rng.choice(CORRUPTIONS)), float(rng.uniform())) for _ in range(n)]
    return {"command": "mesh" if kind == "mesh" else "info",
            "base": str(rng.choice(sorted(BASES))) if kind == "check" else "abdominal_aorta",
            "corruptions": corruptions,
            "format": str(rng.choice(FORMATS)) if kind == "file" else
            str(rng.choice(["stl_binary", "vtp", "obj_quads"])) if kind == "mesh" else "stl_binary",
            "mutation": str(rng.choice(MUTATIONS)) if kind == "file" else "none",
            "seed": seed, "options": MESH_OPTIONS if kind == "mesh" else []}


@lru_cache(maxsize=None)
def base_surface(data_dir: str, name: str) -> Surface:
    """Return the base model as read (in its file's units)."""
    return read_surface(Path(data_dir) / BASES[name][0])


def _mean_edge(s: Surface) -> float:
    edges, _ = unique_edges(s.triangles)
    return float(np.linalg.norm(s.points[edges[:, 0]] - s.points[edges[:, 1]], axis=1).mean())


def _patch(s: Surface, seed_triangle: int, rings: int) -> np.ndarray:
    """Return the mask of triangles within `rings` edge-neighbour steps of seed_triangle."""
    adj = triangle_adjacency(s.triangles)
    mask = np.zeros(s.n_triangles, dtype=bool)
    mask[seed_triangle] = True
    for _ in range(rings):
        mask = mask | (adj @ mask > 0)
    return mask


def corrupt(s: Surface, kind: str, level: float, rng: np.random.Generator) -> tuple[Surface, float]:
    """Return (corrupted surface, scale factor the coordinates now carry) for one corruption.

    `level` in [0, 1] sets its size (patch rings, noise amplitude, number of triangles, offsets).
    """
    p, t = s.points.copy(), s.triangles.copy()
    h = _mean_edge(s)
    size = float(np.linalg.norm(np.ptp(p, axis=0)))
    pick = int(rng.integers(len(t)))
    if kind == "hole":
        return Surface(p, t[~_patch(s, pick, 1 + int(3 * level))]), 1.0
    if kind == "missing":
        drop = rng.choice(len(t), size=1 + int(20 * level), replace=False)
        return Surface(p, np.delete(t, drop, axis=0)), 1.0
    if kind == "noise":
        return Surface(p + rng.normal(scale=(0.01 + 0.6 * level) * h, size=p.shape), t), 1.0
    if kind == "flip_patch":
        mask = _patch(s, pick, 1 + int(4 * level))
        t[mask] = t[mask][:, ::-1]
        return Surface(p, t), 1.0
    if kind in ("duplicate", "reverse_duplicate"):
        extra = t[rng.choice(len(t), size=1 + int(30 * level), replace=False)]
        return Surface(p, np.vstack([t, extra[:, ::-1] if kind == "reverse_duplicate" else extra])), 1.0
    if kind == "fin":
        edges, _, count = edge_valence(t)
        e = edges[rng.choice(len(edges), size=1 + int(3 * level), replace=False)]
        mid = p[e].mean(axis=1)
        apex = mid + (1 + 10 * level) * h * rng.normal(size=mid.shape)
        fins = np.column_stack([e, len(p) + np.arange(len(e))])
        return Surface(np.vstack([p, apex]), np.vstack([t, fins])), 1.0
    if kind == "debris":
        k = 1 + int(4 * level)
        direction = rng.normal(size=(k, 3))
        centres = 0.5 * (p.min(axis=0) + p.max(axis=0)) + (0.6 + 0.4 * rng.uniform(size=(k, 1))) * size * \
            direction / np.linalg.norm(direction, axis=1, keepdims=True)
        pieces = [_octahedron(c, (0.5 + 2 * level) * h) for c in centres]
        pts = [p] + [q for q, _ in pieces]
        offsets = np.cumsum([len(p)] + [len(q) for q, _ in pieces])
        tris = [t] + [f + o for (_, f), o in zip(pieces, offsets[:-1])]
        return Surface(np.vstack(pts), np.vstack(tris)), 1.0
    if kind == "overlap_copy":
        shift = (1e-4 + level) * h * rng.normal(size=3)
        return Surface(np.vstack([p, p + shift]), np.vstack([t, t + len(p)])), 1.0
    if kind in ("nan", "inf"):
        p[rng.choice(len(p), size=1 + int(5 * level), replace=False), int(rng.integers(3))] = \
            np.nan if kind == "nan" else np.inf
        return Surface(p, t), 1.0
    if kind == "huge":
        return Surface(p * 10 ** (3 + 9 * level), t), 10 ** (3 + 9 * level)
    if kind == "tiny":
        return Surface(p * 10 ** (-3 - 9 * level), t), 10 ** (-3 - 9 * level)
    if kind == "far":  # scanner coordinates, up to 1e5 mm (beyond, see benchmarks/README.md)
        direction = rng.normal(size=3)
        return Surface(p + 10 ** (4 + level) * direction / np.linalg.norm(direction), t), 1.0
    if kind == "collinear":  # every triangle degenerate
        return Surface(p[:, :1] * np.array([[1.0, 0.5, 0.25]]), t), 1.0
    if kind == "metres":
        return Surface(p / 1000, t), 1e-3
    raise ValueError(kind)


def _octahedron(centre: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Return (points, outward triangles) of a small closed octahedron."""
    q = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return centre + radius * q, f


def write_case(s: Surface, fmt: str, mutation: str, folder: Path, rng: np.random.Generator) -> Path:
    """Return the path of `s` written in `fmt`, then mutated (truncated, gzipped, mislabelled, ...)."""
    suffix = {"stl_binary": ".stl", "stl_ascii": ".stl", "obj_quads": ".obj", "ply": ".ply", "vtp": ".vtp",
              "vtu": ".vtu"}[fmt]
    path = folder / f"case{suffix}"
    if fmt in ("stl_binary", "vtp", "vtu", "ply"):
        with np.errstate(all="ignore"):
            write_surface(path, s)
    elif fmt == "stl_ascii":
        import meshio

        with np.errstate(all="ignore"):
            meshio.write(path, meshio.Mesh(s.points, [("triangle", s.triangles)]), file_format="stl", binary=False)
    else:
        _write_obj_quads(path, s)
    data = path.read_bytes()
    if mutation == "truncate":
        path.write_bytes(data[: int(len(data) * rng.uniform(0.05, 0.95))])
    elif mutation == "gzip":
        path.write_bytes(gzip.compress(data))
    elif mutation == "mislabel":
        other = {".stl": ".vtp", ".obj": ".stl", ".ply": ".obj", ".vtp": ".stl", ".vtu": ".ply"}[suffix]
        path = path.rename(path.with_suffix(other))
    elif mutation == "flip_bytes":
        raw = bytearray(data)
        where = rng.choice(len(raw), size=max(1, len(raw) // 2000), replace=False)
        for i in where:
            raw[i] = int(rng.integers(256))
        path.write_bytes(bytes(raw))
    elif mutation == "malformed_xml":
        text = data.decode("latin-1")
        cut = text.find("</")
        path.write_bytes((text[:cut] + text[cut + 2:] if cut >= 0 else text[: len(text) // 2]).encode("latin-1"))
    return path


def _write_obj_quads(path: Path, s: Surface) -> None:
    """Write an OBJ whose faces are quads (pairs of neighbouring triangles) where a pair is free, else triangles."""
    t = s.triangles
    edges, inverse, count = edge_valence(t)
    owners = np.argsort(inverse, kind="stable") // 3
    start = np.r_[0, np.cumsum(count)]
    used = np.zeros(len(t), dtype=bool)
    faces = []
    for e in np.flatnonzero(count == 2):  # greedy matching: one pass, a few thousand edges
        a, b = owners[start[e]], owners[start[e] + 1]
        if used[a] or used[b]:
            continue
        u, v = edges[e]
        ta = np.roll(t[a], -int(np.flatnonzero((t[a] != u) & (t[a] != v))[0]))  # (apex, x, y), x->y shared
        apex_b = int(t[b][(t[b] != u) & (t[b] != v)][0])
        faces.append([ta[0], ta[1], apex_b, ta[2]])
        used[a] = used[b] = True
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in s.points.tolist()]
    lines += ["f " + " ".join(str(i + 1) for i in f) for f in faces]
    lines += ["f " + " ".join(str(i + 1) for i in f) for f in t[~used].tolist()]
    path.write_text("\n".join(lines) + "\n")


@contextlib.contextmanager
def captured_fds():
    """Yield a dict that gets 'out' and 'err': everything written to file descriptors 1 and 2 inside."""
    import sys

    result = {}
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = os.dup(1), os.dup(2)
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        try:
            yield result
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
            for name, f in (("out", out), ("err", err)):
                f.seek(0)
                result[name] = f.read().decode(errors="replace")


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """Return (exit code, stdout, stderr) of `vascfem argv` run in this process."""
    import sys

    from vascfem.app.cli import main

    with captured_fds() as cap:
        old = sys.stdout, sys.stderr
        sys.stdout, sys.stderr = os.fdopen(os.dup(1), "w"), os.fdopen(os.dup(2), "w")
        try:
            code = main([str(a) for a in argv])
        finally:
            sys.stdout.close()
            sys.stderr.close()
            sys.stdout, sys.stderr = old
    return code, cap["out"], cap["err"]


def run_case(case: dict, data_dir, folder: Path) -> dict:
    """Return the outcome of one case: exit code, its error line, the violations of the rule (empty: clean)."""
    rng = np.random.default_rng(case["seed"])
    s = base_surface(str(data_dir), case["base"])
    scale = BASES[case["base"]][1]
    for kind, level in case["corruptions"]:
        s, factor = corrupt(s, kind, level, rng)
        if kind != "metres":
            scale /= factor  # the user gives the scale that fits the file, except when they forget it
    folder.mkdir(parents=True, exist_ok=True)
    inputs = folder / "in"
    out_dir = folder / "out"
    inputs.mkdir()
    out_dir.mkdir()
    path = write_case(s, case["format"], case["mutation"], inputs, rng)
    if case["command"] == "info":
        argv = ["info", path, "--json"]
        outputs = []
    else:
        outputs = [out_dir / f"mesh{suffix}" for suffix in case.get("outputs", [".msh"])]
        argv = ["mesh", path, "--json", "--timeout", "300", *sum((["-o", o] for o in outputs), []),
                *case.get("options", [])]
    argv += ["--scale", repr(float(scale))]
    code, out, err = run_cli(argv)
    violations = []
    lines = err.strip().splitlines()
    left = sorted(p.name for p in out_dir.iterdir())
    if code not in (0, 2, 3):
        violations.append(f"exit code {code}")
    if "Traceback" in err or "internal error" in err:
        violations.append("internal error / traceback")
    if code != 0:
        if len(lines) != 1 or not lines[0].startswith(f"vascfem {case['command']}: error: "):
            violations.append(f"stderr is not one error line: {err[-500:]!r}")
        if left:
            violations.append(f"output left on failure: {left}")
    else:
        if err.strip():
            violations.append(f"stderr not empty on success: {err[-500:]!r}")
        summary = json.loads(out)
        warnings = summary.get("warnings", summary.get("repairs", []) + summary.get("notes", []))
        named = {k for k, _ in case["corruptions"]} & REPAIRED
        if named and not warnings:
            violations.append(f"{sorted(named)} repaired without a warning")
        expected = sorted({o.name for o in outputs} | {o.with_suffix(".h5").name for o in outputs if o.suffix == ".xdmf"}
                          | {f"{o.stem}.boundaries.json" for o in outputs})  # the boundary metadata beside each mesh
        if left != expected:
            violations.append(f"outputs {left}, expected {expected}")
        for o in outputs:
            violations += _mesh_problems(o)
    return {"exit": code, "message": lines[-1] if lines else "", "violations": violations}


def _mesh_problems(path: Path) -> list[str]:
    """Return what is wrong with a written mesh: unreadable, empty, or a cell of non-positive volume."""
    import exporters
    from vascfem.volume.measures import tet_volumes

    try:
        mesh = exporters.read(path)
    except Exception as err:  # the check is that a written mesh reads back at all
        return [f"{path.name} does not read back: {err}"]
    tets = [b.data for b in mesh.cells if b.type.startswith("tetra")]
    if not mesh.cells or sum(len(b.data) for b in mesh.cells) == 0:
        return [f"{path.name} has no cells"]
    if tets and (tet_volumes(mesh.points, np.vstack([t[:, :4] for t in tets])) <= 0).any():
        return [f"{path.name} has tetrahedra of non-positive volume"]
    return []
