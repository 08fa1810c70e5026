"""Closed surfaces opened by the ends stage (issue 14): the capped aorta, rounded tips, closed marching cubes.

    python benchmarks/ends.py [aorta] [full] [domes] [closed[:SPACING]] [open[:SPACING]]   (default: aorta domes closed;
                                        SPACING × the smallest end radius, default 0.2 closed, 0.1 open)

aorta:  offsets of the capped aorta's new openings (area centroids) from the hand-cut ones of `abdominal_aorta.stl`,
        in R: from their area centroids and from the manifest's centres; vertex means; radius ratios.
full:   the capped aorta's offsets for other values of tips.FULL (`tips.past_shoulder`), and the depth behind each clean
        shared end of its first full section (`tests/test_ends.py::full_section`).
domes:  `tests/test_ends.py::domed` blobs 0.3–1.5 R long, tilted 0/15/25°, on the carotid, the aneurysm and the
        ICA: surfaces refused, ends left closed (no opening within 1 R), area-centroid offsets of the others
        (max / mean, R), area-equivalent radius error (max).
closed: closed marching-cubes surfaces (`tests/marching.py`, closed=True; the carotid also with the border turned
        20°): ends, kinds, CPU s of `open_ends`, area-centroid offset from where the crop plane cut each end and
        area-equivalent radius ratio.
open:   the open marching-cubes surfaces of tests/test_marching_cubes.py (ends open where the image border cuts
        them, staircase walls): CPU s of `open_ends`, which looks for flat caps on every seed of the staircase.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from marching import marching_cubes_surface  # noqa: E402
from test_ends import area_centroid, domed, full_section  # noqa: E402

from vascfem.centerlines.compute import compute_centerlines  # noqa: E402
from vascfem.errors import BadInputError  # noqa: E402
from vascfem.model import Surface  # noqa: E402
from vascfem.pipeline import load_model, run_pipeline  # noqa: E402
from vascfem.surface.check import repair_surface  # noqa: E402
from vascfem.surface import tips  # noqa: E402
from vascfem.surface.ends import open_ends  # noqa: E402
from vascfem.surface.io import read_surface  # noqa: E402
from vascfem.surface.openings import find_openings  # noqa: E402

DATA = Path(os.environ.get("VASCFEM_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
SCALES = {"ica_tube": 1.0, "carotid_bifurcation": 1000.0, "cerebral_aneurysm": 1000.0, "abdominal_aorta": 1.0}


def aorta() -> None:
    print("| end (R) | offset from the hand rim's area centroid / R | from the manifest's centre / R | "
          "vertex-mean offset / R | radius ratio |\n|---|---|---|---|---|")
    for radius, by_area, by_manifest, by_mean, ratio in _aorta_offsets():
        print(f"| {radius:.2f} | {by_area:.3f} | {by_manifest:.3f} | {by_mean:.3f} | {ratio:.3f} |")


def _aorta_offsets() -> list[tuple]:
    """Return per end of `abdominal_aorta.stl` (radius, offsets in R of the capped file's new opening from the hand
    rim's area centroid, from the manifest's centre, by vertex means; the radius ratio)."""
    hand = read_surface(DATA / "abdominal_aorta.stl")
    manifest = json.loads((DATA / "manifest.json").read_text())
    loops = next(m for m in manifest["models"] if m["id"] == "abdominal_aorta")["surfaces"][0]["stats"]["loops"]
    model = run_pipeline(DATA / "abdominal_aorta_capped.stl", until="openings")
    rows = []
    for loop in find_openings(hand):
        o = min(model.openings, key=lambda q: np.linalg.norm(q.center - loop.center))
        ours = area_centroid(model.reference.points[o.rim])
        listed = min(loops, key=lambda m: np.linalg.norm(np.array(m["center"]) - loop.center))
        rows.append((loop.radius, *(np.linalg.norm(ours - c) / loop.radius for c in (
            area_centroid(hand.points[loop.rim]), np.array(listed["center"]))),
            np.linalg.norm(o.center - loop.center) / loop.radius, o.radius / loop.radius))
    return rows


def full() -> None:
    """The capped aorta's offsets for other values of tips.FULL, and where each clean shared end becomes full."""
    print("| FULL | " + " | ".join(f"R {r:.2f}: from the hand centroid / the manifest" for r, *_ in _aorta_offsets())
          + " |\n|---|---|---|---|")
    kept = tips.FULL
    for value in (0.99, 0.9925, 0.994, 0.995, 0.996, 0.997, 0.9975):
        tips.FULL = value
        print(f"| {value} | " + " | ".join(f"{a:.3f} / {m:.3f}" for _, a, m, _, _ in _aorta_offsets()) + " |")
    tips.FULL = kept
    print("\n| model | depth of the first full section behind each clean end (R) |\n|---|---|")
    for model_id in ("carotid_bifurcation", "cerebral_aneurysm", "ica_tube", "abdominal_aorta"):
        surface, _ = repair_surface(read_surface(DATA / f"{model_id}.stl", scale=SCALES[model_id]))
        print(f"| {model_id} | " + ", ".join(f"R {o.radius:.2f}: {full_section(surface, o)[0]:.2f}"
                                             for o in find_openings(surface)) + " |")


def domes() -> None:
    refused, lost, offsets, radius_errors = 0, 0, [], []
    for model_id in ("carotid_bifurcation", "cerebral_aneurysm", "ica_tube"):
        surface, _ = repair_surface(read_surface(DATA / f"{model_id}.stl", scale=SCALES[model_id]))
        clean = find_openings(surface)
        for length in (0.3, 0.6, 1.0, 1.5):
            for tilt in (0.0, 15.0, 25.0):
                try:
                    opened, _ = open_ends(domed(surface, length, tilt), centerlines=compute_centerlines)
                except BadInputError:
                    refused += 1
                    continue
                openings = find_openings(opened)
                for o in clean:
                    new = min(openings, key=lambda q: np.linalg.norm(q.center - o.center))
                    offset = np.linalg.norm(area_centroid(opened.points[new.rim]) - area_centroid(surface.points[o.rim]))
                    if offset > o.radius:  # the nearest opening is another end's: this one was left closed
                        lost += 1
                        continue
                    offsets.append(offset / o.radius)
                    radius_errors.append(abs(np.sqrt(new.area / o.area) - 1))
    print(f"| surfaces | refused | ends left closed | offset max / mean (R) | equivalent-radius error max |\n"
          f"|---|---|---|---|---|\n| 36 | {refused} | {lost} | {max(offsets):.3f} / {np.mean(offsets):.3f} | "
          f"{100 * max(radius_errors):.1f}% |")


def closed(spacing: float) -> None:
    from test_segmented_closed import TILT, _turn, where_the_crop_cuts

    print("| model | triangles | ends | open_ends CPU s | offset / R | radius ratio |\n|---|---|---|---|---|---|")
    for model_id, tilt in (("carotid_bifurcation", 0.0), ("carotid_bifurcation", TILT), ("abdominal_aorta", 0.0),
                           ("cerebral_aneurysm", 0.0)):
        scale = SCALES[model_id]
        path = DATA / f"{model_id}.stl"
        clean = load_model(path, scale=scale).openings
        surface, facts = marching_cubes_surface(path, scale=scale, closed=True, rotation=_turn(tilt),
                                                spacing=spacing * min(o.radius for o in clean))
        s = Surface(surface.points * scale, surface.triangles)
        start = time.process_time()
        opened, cuts = open_ends(s, centerlines=compute_centerlines)
        seconds = time.process_time() - start
        openings = find_openings(opened)
        rows = []
        for o, face in zip(clean, facts["crop_faces"]):
            expected = where_the_crop_cuts(o, face)
            q = min(openings, key=lambda q: np.linalg.norm(q.center - expected))
            rows.append((np.linalg.norm(area_centroid(opened.points[q.rim]) - expected) / o.radius, np.sqrt(q.area / o.area)))
        kinds = ", ".join(sorted({c.kind for c in cuts}))
        name = model_id + (f", border turned {tilt:g}°" if tilt else "")
        print(f"| {name} | {s.n_triangles:,} | {len(cuts)} ({kinds}) | {seconds:.1f} | "
              f"{', '.join(f'{a:.3f}' for a, _ in rows)} | {', '.join(f'{b:.3f}' for _, b in rows)} |")


def open_mc(spacing: float) -> None:
    print("| model | triangles | open_ends CPU s | ends changed |\n|---|---|---|---|")
    for model_id in ("carotid_bifurcation", "abdominal_aorta", "cerebral_aneurysm"):
        scale = SCALES[model_id]
        path = DATA / f"{model_id}.stl"
        clean = load_model(path, scale=scale).openings
        surface, _ = marching_cubes_surface(path, scale=scale, spacing=spacing * min(o.radius for o in clean))
        s = Surface(surface.points * scale, surface.triangles)
        start = time.process_time()
        _, cuts = open_ends(s, centerlines=compute_centerlines)
        print(f"| {model_id} | {s.n_triangles:,} | {time.process_time() - start:.1f} | {len(cuts)} |", flush=True)


if __name__ == "__main__":
    parts = sys.argv[1:] or ["aorta", "domes", "closed"]
    for part in parts:
        name, _, value = part.partition(":")
        print(f"\n### {part}\n")
        if name == "open":
            open_mc(float(value or 0.1))
        else:
            {"aorta": aorta, "domes": domes, "full": full}.get(name, lambda: closed(float(value or 0.2)))()
