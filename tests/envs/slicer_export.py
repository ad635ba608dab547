"""A synthetic 3D Slicer centerline export made from shipped patient P01, for the import tests.

What Slicer's Extract Centerline leaves a user with (one `.mrk.json` Curve per branch, named
"Centerline curve (k)", with a "Radius" measurement per control point; Slicer developer guide,
"Markups json file format"), built from our own generated geometry so no patient data ships:

- every P01 vessel as one curve under a generic name, in shuffled order, every third reversed;
- four curves renamed by hand the way users do: "Centerline curve - LCCA", "- RCCA", "- LVA",
  "- RVA";
- the left subclavian split into two curves that meet end to end;
- a loop: both vertebrals extended to one confluence, where a basilar starts; two posterior
  cerebral arteries leave the basilar's top (extra vessels: outside our vocabulary).

`python -m tests.envs.slicer_export tests/envs/data/slicer_export` rewrites the shipped copy;
`test_shipped_export_is_what_the_writer_makes` checks the two agree.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from envs.anatomy.patients import load_patient
from envs.io_utils import atomic_write_text

SCHEMA = "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/Schema/markups-schema-v1.0.3.json#"
HAND_NAMES = {
    "left_common_carotid": "Centerline curve - LCCA",
    "right_common_carotid": "Centerline curve - RCCA",
    "left_vertebral": "Centerline curve - LVA",
    "right_vertebral": "Centerline curve - RVA",
}
#: Vessels the label map leaves out, so they stay extra vessels under their generic curve names.
UNMAPPED = ("right_external_carotid", "left_external_carotid")
BASILAR_RADIUS_MM, PCA_RADIUS_MM = 1.5, 1.1


def _line(a, b, step_mm: float = 1.5) -> np.ndarray:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / step_mm)) + 1)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def export_curves() -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """(curve name, vessel it shows or '' for an extra, points LPS mm, radii mm), in file order."""
    patient = load_patient("P01")
    pieces: dict[str, tuple[np.ndarray, np.ndarray]] = {
        n: (v.points_mm.copy(), v.radii_mm.copy()) for n, v in patient.vessels.items()
    }
    # The loop: both vertebrals run on to one confluence, 15 mm above the midpoint of their ends.
    right_end, left_end = pieces["right_vertebral"][0][-1], pieces["left_vertebral"][0][-1]
    confluence = 0.5 * (right_end + left_end) + np.array([0.0, 0.0, 15.0])
    for side in ("right_vertebral", "left_vertebral"):
        points, radii = pieces[side]
        tail = _line(points[-1], confluence)[1:]
        pieces[side] = (np.concatenate([points, tail]), np.concatenate([radii, np.full(len(tail), radii[-1])]))
    top = confluence + np.array([0.0, -3.0, 28.0])
    basilar = _line(confluence, top)
    extras = {
        "basilar": (basilar, np.full(len(basilar), BASILAR_RADIUS_MM)),
        "right_pca": (_line(top, top + np.array([-24.0, 6.0, 4.0])), None),
        "left_pca": (_line(top, top + np.array([24.0, 6.0, 4.0])), None),
    }
    # The left subclavian in two pieces sharing their joint point.
    points, radii = pieces.pop("left_subclavian")
    half = len(points) // 2
    pieces["left_subclavian#1"] = (points[: half + 1], radii[: half + 1])
    pieces["left_subclavian#2"] = (points[half:], radii[half:])
    for name, (points, radii) in extras.items():
        pieces[name] = (points, np.full(len(points), PCA_RADIUS_MM) if radii is None else radii)

    order = np.random.default_rng(7).permutation(sorted(pieces))
    curves = []
    for k, key in enumerate(order):
        points, radii = pieces[key]
        if k % 3 == 2:
            points, radii = points[::-1], radii[::-1]
        vessel = "" if key in extras else key.split("#")[0]
        curves.append((HAND_NAMES.get(key, f"Centerline curve ({k})"), vessel, points, radii))
    return curves


def label_map() -> dict[str, str]:
    """The map a user writes from the tree drawing: generic curve name -> vessel name."""
    return {
        name: vessel
        for name, vessel, _, _ in export_curves()
        if vessel and name not in HAND_NAMES.values() and vessel not in UNMAPPED
    }


def markup_document(name: str, points: np.ndarray, radii: np.ndarray) -> dict:
    points = np.round(points, 3)
    return {
        "@schema": SCHEMA,
        "markups": [
            {
                "type": "Curve",
                "coordinateSystem": "LPS",
                "coordinateUnits": "mm",
                "name": name,
                "controlPoints": [
                    {"id": str(i + 1), "label": f"{name}-{i + 1}", "position": p.tolist(), "positionStatus": "defined"}
                    for i, p in enumerate(points)
                ],
                "measurements": [
                    {
                        "name": "Radius",
                        "enabled": True,
                        "units": "mm",
                        "controlPointValues": np.round(radii, 3).tolist(),
                    }
                ],
            }
        ],
    }


def write_export(folder: Path) -> Path:
    """Write the export (one file per curve, named after it) and `labels.yaml` into `folder`."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name, _, points, radii in export_curves():
        atomic_write_text(folder / f"{name}.mrk.json", json.dumps(markup_document(name, points, radii)) + "\n")
    lines = ["# curve name (or file name) -> vessel name; unlisted curves stay extra vessels"]
    lines += [f'"{curve}": {vessel}' for curve, vessel in sorted(label_map().items())]
    atomic_write_text(folder / "labels.yaml", "\n".join(lines) + "\n")
    return folder


if __name__ == "__main__":
    print(write_export(Path(sys.argv[1])))
