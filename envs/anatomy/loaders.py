"""Load a patient's vessel graph from our JSON, 3D Slicer markups curves or VMTK/Slicer centerline models.

The paper built its ten patients from CTA in 3D Slicer (v5.8): segment, extract centerlines with
radii, join the arch/cerebral and the abdominal/thoracic trees (Robertshaw et al., MICCAI 2025,
"Data collection"). Users bring the same products, so `load_vasculature` reads:

- ``*.json`` in our own format (`Vasculature.to_dict`), with explicit parents;
- ``*.mrk.json``: 3D Slicer markups (schema v1.0.x, see the Slicer developer guide, "Markups
  json file format"), one file with one or more ``Curve`` markups, or a folder of such files.
  Positions are ``markups[].controlPoints[].position`` in ``coordinateSystem`` LPS (the default)
  or RAS, in ``coordinateUnits`` (mm by default; cm and m are converted). The radius per point
  is a measurement named "Radius" with one ``controlPointValues`` entry per control point (as
  Slicer's Extract Centerline writes it); a "radius" number on every control point is accepted
  too. The vessel name is the markup's ``name``, else its ``label``, else (for a file holding a
  single curve) the file name without ``.mrk.json``.
- ``*.vtp``: a VTK XML polydata centerline model (VMTK, Slicer's Extract Centerline "centerline
  model"), read with the optional ``vtk`` package. See `_read_vtp` for the structure accepted.

Our patient frame is LPS in mm (+x patient-left, -y anterior, +z cranial), so LPS positions are
taken as they are and RAS positions have x and y negated.

Labelling. A curve's own name gives its vessel when it is a canonical `VESSEL_NAMES` entry or
one of `VESSEL_ALIASES` (also after a Slicer-style "Centerline curve - " prefix, see
`own_vessel_name`). A label map (`names=`, see `load_label_map`) names the others, by curve or
file name, and merges curves mapped to one vessel. Every other curve is kept as an extra vessel
named after the curve: exports hold more than our vocabulary (the basilar, intracranial
branches) and each of them is lumen a device can enter. Markups and centerline models carry no
parents, so `vasculature_from_curves` infers the tree and each vessel's direction (see its
docstring), names any junction that closes a cycle, and measures arch type and branching.
Every error is a `VasculatureError` naming the file and the element (markup index, cell index
or vessel) and what would be valid.
"""

from __future__ import annotations

import json
import re
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from envs.anatomy.pathfinder import cycle_junctions
from envs.anatomy.vasculature import (
    ATTACH_TOLERANCE_RADII,
    FORMAT_NAME,
    VESSEL_NAMES,
    Vasculature,
    VasculatureError,
    Vessel,
    is_extra_vessel,
)

#: Accepted alternative names, per canonical vessel (the canonical name itself is always accepted).
#: Matching ignores case, spaces, dashes, underscores and dots, and the word "artery"; the side may be
#: written "right"/"r"/"rt" or "left"/"l"/"lt", before or after the rest ("R ICA", "ICA_R", "Left ICA").
VESSEL_ALIASES: dict[str, tuple[str, ...]] = {
    "right_common_femoral": ("RCFA", "right CFA", "right femoral"),
    "right_external_iliac": ("REIA", "right EIA"),
    "right_common_iliac": ("RCIA", "right CIA"),
    "left_common_iliac": ("LCIA", "left CIA"),
    "left_external_iliac": ("LEIA", "left EIA"),
    "left_common_femoral": ("LCFA", "left CFA", "left femoral"),
    "abdominal_aorta": ("abdominal aorta", "infrarenal aorta", "AbdAo"),
    "descending_thoracic_aorta": ("descending aorta", "thoracic aorta", "DTA", "DAo", "DescAo"),
    "aortic_arch": ("arch", "aortic arch", "arch of aorta"),
    "ascending_aorta": ("ascending aorta", "AAo", "AscAo"),
    "brachiocephalic_trunk": ("BCT", "BT", "brachiocephalic", "innominate"),
    "right_subclavian": ("RSA", "RSCA", "right SA", "right SCA"),
    "right_common_carotid": ("RCCA", "right CCA"),
    "left_common_carotid": ("LCCA", "left CCA"),
    "left_subclavian": ("LSA", "LSCA", "left SA", "left SCA"),
    "right_internal_carotid": ("RICA", "right ICA"),
    "right_external_carotid": ("RECA", "right ECA"),
    "left_internal_carotid": ("LICA", "left ICA"),
    "left_external_carotid": ("LECA", "left ECA"),
    "right_vertebral": ("RVA", "right VA"),
    "left_vertebral": ("LVA", "left VA"),
}

#: Length units accepted in files and options, as mm per unit.
UNIT_TO_MM: dict[str, float] = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "um": 1e-3}
COORDINATE_SYSTEMS: tuple[str, ...] = ("LPS", "RAS")
#: Point-data array names read as the radius in `.vtp` files (first match wins, case-insensitive).
VTP_RADIUS_ARRAYS: tuple[str, ...] = ("Radius", "MaximumInscribedSphereRadius")
#: Cell-data string array names read as the vessel name in `.vtp` files (first match wins).
VTP_NAME_ARRAYS: tuple[str, ...] = ("Name", "VesselName", "Label")
#: Consecutive points closer than this are merged (Slicer and VMTK sometimes repeat a point).
DUPLICATE_POINT_MM = 1e-6

_SIDE_WORDS = {"right": "right", "r": "right", "rt": "right", "left": "left", "l": "left", "lt": "left"}
_IGNORED_WORDS = {"artery", "arteries"}


def _normalise_label(label: str) -> str:
    words = [w for w in re.findall(r"[a-z0-9]+", label.lower()) if w not in _IGNORED_WORDS]
    words = [_SIDE_WORDS.get(w, w) for w in words]
    if len(words) > 1 and words[-1] in ("right", "left") and words[0] not in ("right", "left"):
        words = [words[-1], *words[:-1]]
    return "".join(words)


def _build_alias_lookup() -> dict[str, str]:
    lookup: dict[str, str] = {}
    for canonical in VESSEL_NAMES:
        for label in (canonical, *VESSEL_ALIASES.get(canonical, ())):
            key = _normalise_label(label)
            if lookup.get(key, canonical) != canonical:
                raise AssertionError(f"alias {label!r} maps to both {lookup[key]!r} and {canonical!r}")
            lookup[key] = canonical
    return lookup


_ALIAS_LOOKUP = _build_alias_lookup()


def canonical_vessel_name(label: str, where: str = "<label>") -> str:
    """The canonical vessel name for `label` (a canonical name or an alias of `VESSEL_ALIASES`)."""
    if not isinstance(label, str) or not label.strip():
        raise VasculatureError(f"{where}: vessel name must be a non-empty string, got {label!r}")
    canonical = _ALIAS_LOOKUP.get(_normalise_label(label))
    if canonical is None:
        raise VasculatureError(
            f"{where}: unknown vessel name {label!r}; valid names are {', '.join(VESSEL_NAMES)} "
            "(or an alias such as RCCA, LCCA, BCT, LSA, RSA, 'R ICA', 'Left ICA'; see loaders.VESSEL_ALIASES)"
        )
    return canonical


def own_vessel_name(label: str) -> str:
    """The vessel a curve's own name gives: canonical if the name (or, for Slicer-style names such
    as "Centerline curve - LCCA", the part after the last " - ") is a canonical name or alias,
    else the name itself, which makes the curve an extra vessel."""
    label = str(label).strip()
    for candidate in (label, label.rsplit(" - ", 1)[-1] if " - " in label else None):
        if candidate:
            canonical = _ALIAS_LOOKUP.get(_normalise_label(candidate))
            if canonical is not None:
                return canonical
    return label


@dataclass
class Curve:
    """One named centerline read from a file, before the tree is inferred."""

    name: str
    points_mm: np.ndarray
    radii_mm: np.ndarray
    where: str
    #: The curve's own name in the file (markup name/label, vtp cell name) and the file it is in.
    label: str = ""
    file: str = ""


# --------------------------------------------------------------------------- entry point
def _file_kind(path: Path) -> str:
    lower = path.name.lower()
    if path.is_dir():
        return "folder"
    if lower.endswith(".mrk.json"):
        return "markups"
    if lower.endswith(".json"):
        return "json"
    if lower.endswith(".vtp"):
        return "vtp"
    raise VasculatureError(
        f"{path}: unsupported file type; expected .json (thrombonav), .mrk.json (3D Slicer markups), "
        "a folder of .mrk.json files, or .vtp (VMTK/Slicer centerline model)"
    )


def read_curves(
    path: str | Path, *, coordinate_system: str | None = None, units: str | None = None
) -> tuple[list[Curve], dict]:
    """The centerline curves of a Slicer `.mrk.json` (file or folder) or a `.vtp`, before labelling.

    Each `Curve` carries its own name (`label`), its file and the vessel that name gives
    (`own_vessel_name`). Returns (curves, metadata about the source). `import_patient.py` draws
    these to help a user write a label map; `load_vasculature` labels them and infers the tree.
    """
    path = Path(path)
    if not path.exists():
        raise VasculatureError(f"{path}: no such file or folder")
    if coordinate_system is not None and str(coordinate_system).upper() not in COORDINATE_SYSTEMS:
        raise VasculatureError(
            f"coordinate_system {coordinate_system!r} is not supported; use one of {', '.join(COORDINATE_SYSTEMS)}"
        )
    if units is not None and units not in UNIT_TO_MM:
        raise VasculatureError(f"units {units!r} is not supported; use one of {', '.join(UNIT_TO_MM)}")
    kind = _file_kind(path)
    if kind == "json":
        data = _read_json(path)
        if not (isinstance(data, Mapping) and "markups" in data and data.get("format") != FORMAT_NAME):
            raise VasculatureError(f"{path}: a thrombonav patient file, not centerline curves")
        kind = "markups"

    def reject(option: str, value, reason: str) -> None:
        if value is not None:
            raise VasculatureError(f"{path}: option {option}={value!r} does not apply: {reason}")

    if kind in ("markups", "folder"):
        reject("coordinate_system", coordinate_system, "markups declare their coordinateSystem")
        reject("units", units, "markups declare their coordinateUnits")
        if kind == "folder":
            files = sorted((p for p in path.iterdir() if p.name.lower().endswith(".mrk.json")), key=_natural_key)
            if not files:
                present = sorted(p.name for p in path.iterdir())[:8]
                raise VasculatureError(
                    f"{path}: folder holds no .mrk.json files (it holds {', '.join(present) or 'nothing'}); "
                    "expected Slicer markups curves, one or more per file, as Extract Centerline exports them"
                )
        else:
            files = [path]
        curves = [curve for file in files for curve in _read_markups(file)]
        return curves, {"loaded_from": "slicer_markups", "files": [f.name for f in files]}
    curves, frame = _read_vtp(path, coordinate_system, units)
    return curves, {"loaded_from": "vtp_centerline_model", **frame}


def load_vasculature(
    path: str | Path,
    *,
    root: str | None = None,
    name: str | None = None,
    coordinate_system: str | None = None,
    units: str | None = None,
    names: Mapping[str, str] | str | Path | None = None,
    mesh: str | Path | None = None,
    clip_to_mesh: bool = False,
    device=None,
) -> Vasculature:
    """Load a vasculature from our JSON, a Slicer `.mrk.json` (file or folder) or a `.vtp` centerline model.

    Options (each rejected where it does not apply, never silently ignored):
    - `root`: the root vessel when the file has no right_common_femoral (markups, vtp only).
    - `name`: the vasculature's name (default: the file or folder name without extensions).
    - `coordinate_system`: "LPS" or "RAS" for `.vtp` files that do not declare one (default LPS,
      Slicer's default for model files). Markups carry theirs (`coordinateSystem`, LPS if absent).
    - `units`: "mm", "cm", "m" or "um" for `.vtp` files (default mm; Vascular Model Repository
      models are in cm). Markups carry theirs (`coordinateUnits`, mm if absent).
    - `names`: a label map (markups, vtp only), see `apply_label_map`: a dict, or a JSON or
      YAML file, from curve name (or file name) to vessel name. Mapping several curves to one
      vessel merges them, in the order they continue each other.
    - `clip_to_mesh`: clip the centerlines to the lumen mesh `mesh` (or, for our JSON, its
      `wall_mesh`), see `envs.anatomy.mesh_clip`: distal ends past the mesh are cut a safe margin
      inside it and mostly-outside extra vessels dropped; each change is printed and recorded in
      `metadata["clip_to_mesh"]`. `device` is the Warp device of the distance query. `mesh` alone
      only names the mesh to clip to (it is not recorded as the wall; `import_patient.py` does that).

    Curves whose name gives no canonical vessel (`own_vessel_name`) and that the map does not
    name stay in the tree as extra vessels named after the curve. The `.vtp` structure accepted
    is described in `_read_vtp`; parents and directions are inferred by `vasculature_from_curves`,
    which also measures arch type and branching where the named vessels allow it.
    """
    path = Path(path)
    if not path.exists():
        raise VasculatureError(f"{path}: no such file or folder")
    label = name if name is not None else _file_stem(path)
    if _file_kind(path) == "json":
        data = _read_json(path)
        if not (isinstance(data, Mapping) and "markups" in data and data.get("format") != FORMAT_NAME):
            for option, value in (
                ("root", root),
                ("coordinate_system", coordinate_system),
                ("units", units),
                ("names", names),
            ):
                if value is not None:
                    raise VasculatureError(
                        f"{path}: option {option}={value!r} does not apply: thrombonav JSON stores "
                        "names, parents, the LPS frame and mm explicitly"
                    )
            vasculature = Vasculature.from_dict(data, source=str(path))
            if name is not None:
                vasculature.name = name
            return _clipped(vasculature, mesh, clip_to_mesh, device)
    curves, metadata = read_curves(path, coordinate_system=coordinate_system, units=units)
    if names is not None:
        label_map, map_source = load_label_map(names, where=f"{path}: label map")
        curves = apply_label_map(curves, label_map, map_source=map_source, source=str(path))
        metadata["label_map"] = map_source
    check_plausible_units(curves, str(path))
    vasculature = vasculature_from_curves(curves, name=label, source=str(path), root=root, metadata=metadata)
    return _clipped(vasculature, mesh, clip_to_mesh, device)


def _clipped(vasculature: Vasculature, mesh, clip_to_mesh: bool, device) -> Vasculature:
    """`vasculature`, clipped to its lumen mesh if asked (`envs.anatomy.mesh_clip`), the changes printed."""
    if not isinstance(clip_to_mesh, bool):
        raise VasculatureError(f"{vasculature.source}: clip_to_mesh must be True or False, got {clip_to_mesh!r}")
    if not clip_to_mesh:
        return vasculature
    mesh = mesh if mesh is not None else vasculature.wall_mesh
    if mesh is None:
        raise VasculatureError(
            f"{vasculature.source}: clip_to_mesh needs a lumen mesh; valid: pass mesh=FILE (--mesh), or a patient "
            "JSON with a wall_mesh"
        )
    # Imported here: the mesh modules (trimesh, Warp) load only for a clip, and build on this one.
    from envs.anatomy.mesh_clip import clip_to_mesh as clip
    from envs.anatomy.mesh_clip import default_margin_mm, format_clip_report
    from envs.anatomy.mesh_walls import closed_lumen_mesh

    clipped, changes = clip(vasculature, closed_lumen_mesh(mesh, vasculature.name), device=device)
    print(format_clip_report(changes, default_margin_mm()))
    return clipped


# --------------------------------------------------------------------------- label maps
def load_label_map(names: Mapping[str, str] | str | Path, where: str = "<label map>") -> tuple[dict[str, str], str]:
    """A label map and where it came from: a dict as given, or a `.json`, `.yaml` or `.yml` file.

    The format is one flat mapping, curve name (or file name) to vessel name, e.g. in YAML::

        "Centerline curve (0)": right_common_femoral
        "Centerline curve (7)": left_subclavian     # two pieces of one vessel:
        "Centerline curve (8)": left_subclavian     #   merged where they meet
        "Centerline curve - LCCA": LCCA             # aliases are accepted

    Values are canonical vessel names or `VESSEL_ALIASES`; curves not named stay extra vessels.
    `where` names a dict map in errors.
    """
    if isinstance(names, Mapping):
        data, source = dict(names), where
    elif isinstance(names, str | Path):
        path = Path(names)
        source = str(path)
        if not path.is_file():
            raise VasculatureError(f"{path}: label map not found (expected a .json, .yaml or .yml file)")
        suffix = path.suffix.lower()
        if suffix == ".json":
            data = _read_json(path)
        elif suffix in (".yaml", ".yml"):
            import yaml

            try:
                data = yaml.safe_load(path.read_text(encoding="utf-8"))
            except yaml.YAMLError as err:
                raise VasculatureError(f"{path}: not valid YAML ({err})") from err
        else:
            raise VasculatureError(f"{path}: label map must be .json, .yaml or .yml, got {path.suffix!r}")
    else:
        raise VasculatureError(f"names must be a dict or a label-map file path, got {type(names).__name__}")
    if not isinstance(data, Mapping) or not data:
        raise VasculatureError(
            f"{source}: a label map is a non-empty mapping from curve name to vessel name, got {data!r:.80}"
        )
    for key, value in data.items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise VasculatureError(
                f"{source}: entry {key!r}: {value!r}: curve names and vessel names must both be strings"
            )
    return {str(k): str(v) for k, v in data.items()}, source


def _file_stem(file: str) -> str:
    return re.sub(r"(\.mrk)?\.(json|vtp)$", "", Path(file).name, flags=re.IGNORECASE)


def apply_label_map(
    curves: Sequence[Curve], label_map: Mapping[str, str], *, map_source: str, source: str
) -> list[Curve]:
    """Rename curves by `label_map` and merge the curves it maps to one vessel.

    A key names a curve by its own name, else by its file name (with or without `.mrk.json`,
    for a file holding one curve). Every key must name exactly one curve and every value must be
    a canonical vessel name or alias. Curves mapped to one vessel must continue each other: they
    are chained end to end (each piece turned as needed), every joint within one lumen radius
    (ATTACH_TOLERANCE_RADII) of the next piece's end; a repeated joint point is merged.
    """
    by_label: dict[str, list[int]] = {}
    by_file: dict[str, list[int]] = {}
    for i, curve in enumerate(curves):
        by_label.setdefault(curve.label, []).append(i)
        for key in {Path(curve.file).name, _file_stem(curve.file)}:
            by_file.setdefault(key, []).append(i)
    assigned: dict[int, tuple[str, str]] = {}  # curve index -> (vessel, key)
    for key, value in label_map.items():
        where = f"{map_source}: entry {key!r}"
        matches = by_label.get(key) or by_file.get(key)
        if not matches:
            known = ", ".join(repr(c.label) for c in curves)
            raise VasculatureError(
                f"{where} names no curve of {source}; its curves are {known} (file names are accepted too)"
            )
        if len(matches) > 1:
            raise VasculatureError(
                f"{where} matches {len(matches)} curves ({', '.join(curves[i].where for i in matches)}); "
                "name each curve by its own name"
            )
        vessel = canonical_vessel_name(value, where)
        i = matches[0]
        if i in assigned:
            raise VasculatureError(f"{where}: curve {curves[i].label!r} is already mapped by entry {assigned[i][1]!r}")
        assigned[i] = (vessel, key)
    groups: dict[str, list[tuple[Curve, bool]]] = {}
    for i, curve in enumerate(curves):
        vessel = assigned[i][0] if i in assigned else curve.name
        renamed = Curve(vessel, curve.points_mm, curve.radii_mm, curve.where, curve.label, curve.file)
        groups.setdefault(vessel, []).append((renamed, i in assigned))
    out: list[Curve] = []
    for vessel, pieces in groups.items():
        if len(pieces) > 1 and all(mapped for _, mapped in pieces):
            out.append(_merge_pieces(vessel, [c for c, _ in pieces], map_source))
        else:
            out.extend(c for c, _ in pieces)  # duplicates are reported by vasculature_from_curves
    return out


def _merge_pieces(vessel: str, pieces: Sequence[Curve], map_source: str) -> Curve:
    cleaned = [_clean_curve(p) for p in pieces]
    points, radii = cleaned[0].points_mm, cleaned[0].radii_mm
    used, remaining = [cleaned[0]], list(cleaned[1:])
    while remaining:
        best = None  # (gap, index, append at the chain's end, flip the piece)
        nearest = []
        for i, piece in enumerate(remaining):
            closest = np.inf
            for at_end in (True, False):
                for flip in (False, True):
                    p_pts = piece.points_mm[::-1] if flip else piece.points_mm
                    p_rad = piece.radii_mm[::-1] if flip else piece.radii_mm
                    chain_k, piece_k = (-1, 0) if at_end else (0, -1)
                    gap = float(np.linalg.norm(points[chain_k] - p_pts[piece_k]))
                    limit = ATTACH_TOLERANCE_RADII * min(float(radii[chain_k]), float(p_rad[piece_k]))
                    closest = min(closest, gap)
                    if gap <= limit + 1e-6 and (best is None or gap < best[0]):
                        best = (gap, i, at_end, flip)
            nearest.append(closest)
        if best is None:
            gaps = "; ".join(
                f"{p.where} ends {d:.2f} mm from the nearest end of {', '.join(u.where for u in used)}"
                for p, d in zip(remaining, nearest, strict=True)
            )
            raise VasculatureError(
                f"{map_source}: curves mapped to {vessel!r} do not touch: {gaps}; pieces of one vessel "
                f"must continue each other end to end (within {ATTACH_TOLERANCE_RADII:g} lumen radius)"
            )
        gap, i, at_end, flip = best
        piece = remaining.pop(i)
        used.append(piece)
        p_pts = piece.points_mm[::-1] if flip else piece.points_mm
        p_rad = piece.radii_mm[::-1] if flip else piece.radii_mm
        if at_end:
            skip = 1 if gap <= DUPLICATE_POINT_MM else 0
            points, radii = np.concatenate([points, p_pts[skip:]]), np.concatenate([radii, p_rad[skip:]])
        else:
            keep = len(p_pts) - (1 if gap <= DUPLICATE_POINT_MM else 0)
            points, radii = np.concatenate([p_pts[:keep], points]), np.concatenate([p_rad[:keep], radii])
    where = " + ".join(p.where for p in used)
    return Curve(vessel, points, radii, where, " + ".join(p.label for p in used), used[0].file)


#: Plausible lumen radii (mm). An adult aorta is 10-18 mm in radius, a common carotid 3-4 mm, an
#: internal carotid about 2.3 mm (Krejza et al., Stroke 2006); CTA voxels are about 0.5 mm, so
#: half of an export's centerline having a radius below one voxel means the numbers are not mm.
MIN_MEDIAN_RADIUS_MM = 0.5
#: No artery is wider than this in radius (a giant aneurysm aside): larger means um written as mm.
MAX_RADIUS_MM = 60.0


def check_plausible_units(curves: Sequence[Curve], source: str) -> None:
    """Reject an export whose lumen sizes are off by a unit factor (cm, m or um declared as mm)."""
    radii = [c.radii_mm for c in curves if len(c.radii_mm)]
    if not radii:
        return
    biggest = max(curves, key=lambda c: float(np.max(c.radii_mm)) if len(c.radii_mm) else 0.0)
    largest, median = float(np.max(biggest.radii_mm)), float(np.median(np.concatenate(radii)))
    if median < MIN_MEDIAN_RADIUS_MM:
        raise VasculatureError(
            f"{source}: the median lumen radius is {median:.3g} mm (largest {largest:.3g} mm, "
            f"{biggest.where}); below {MIN_MEDIAN_RADIUS_MM:g} mm, about one CTA voxel, the curves "
            "look like cm or m declared as mm: set coordinateUnits (markups) or units (vtp) to what "
            "the file holds"
        )
    if largest > MAX_RADIUS_MM:
        raise VasculatureError(
            f"{source}: the largest lumen radius is {largest:.3g} mm ({biggest.where}); arteries are at "
            f"most {MAX_RADIUS_MM:g} mm, so the curves look like um declared as mm: set coordinateUnits or units"
        )


def _natural_key(path: Path) -> list:
    """Sort key that orders "curve (2)" before "curve (10)", as a person reads Slicer's numbering."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


def _read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise VasculatureError(f"{path}: not valid JSON ({err})") from err
    except (OSError, UnicodeDecodeError) as err:
        raise VasculatureError(f"{path}: cannot be read ({err})") from err


def _unit_factor(value, where: str, what: str) -> float:
    if isinstance(value, list | tuple) and value and all(v == value[0] for v in value):
        value = value[0]
    if not isinstance(value, str) or value.strip().lower() not in UNIT_TO_MM:
        raise VasculatureError(f"{where}: {what} {value!r} is not supported; use one of {', '.join(UNIT_TO_MM)}")
    return UNIT_TO_MM[value.strip().lower()]


def _frame_to_patient(points: np.ndarray, coordinate_system: str) -> np.ndarray:
    """Convert positions to our LPS patient frame (+x left, +y posterior, +z cranial)."""
    if coordinate_system == "RAS":
        return points * np.array([-1.0, -1.0, 1.0])
    return points


# --------------------------------------------------------------------------- Slicer markups
def _read_markups(path: Path) -> list[Curve]:
    data = _read_json(path)
    if not isinstance(data, Mapping) or not isinstance(data.get("markups"), list) or not data["markups"]:
        raise VasculatureError(f"{path}: not a Slicer markups file (expected a non-empty 'markups' list)")
    markups = data["markups"]
    stem = re.sub(r"(\.mrk)?\.json$", "", path.name, flags=re.IGNORECASE)
    curves = []
    for i, markup in enumerate(markups):
        where = f"{path}: markups[{i}]"
        if not isinstance(markup, Mapping):
            raise VasculatureError(f"{where}: expected a JSON object, got {type(markup).__name__}")
        kind = markup.get("type")
        if kind != "Curve":
            hint = " (a closed curve cannot be a vessel centerline)" if kind == "ClosedCurve" else ""
            raise VasculatureError(
                f"{where}: markup type {kind!r} is not supported{hint}; vessel centerlines are 'Curve'"
            )
        label = markup.get("name") or markup.get("label") or (stem if len(markups) == 1 else None)
        if not label:
            raise VasculatureError(
                f"{where}: curve has no 'name' or 'label'; a file with several curves must name each one"
            )
        where = f"{where} ({label!r})"
        vessel = own_vessel_name(str(label))

        system = str(markup.get("coordinateSystem", "LPS")).upper()
        if system not in COORDINATE_SYSTEMS:
            raise VasculatureError(
                f"{where}: coordinateSystem {markup.get('coordinateSystem')!r} is not supported; "
                f"use one of {', '.join(COORDINATE_SYSTEMS)}"
            )
        factor = _unit_factor(markup.get("coordinateUnits", "mm"), where, "coordinateUnits")

        control_points = markup.get("controlPoints")
        if not isinstance(control_points, list):
            raise VasculatureError(f"{where}: 'controlPoints' must be a list")
        positions = []
        for j, cp in enumerate(control_points):
            position = cp.get("position") if isinstance(cp, Mapping) else None
            try:
                xyz = [float(c) for c in position]
            except (TypeError, ValueError):
                xyz = []
            if len(xyz) != 3:
                raise VasculatureError(f"{where}: controlPoints[{j}] has no 3-number 'position' (got {position!r})")
            positions.append(xyz)
        points = _frame_to_patient(np.array(positions, dtype=np.float64).reshape(-1, 3) * factor, system)
        radii = _markup_radii(markup, control_points, where, factor)
        curves.append(Curve(vessel, points, radii, where, str(label).strip(), str(path)))
    return curves


def _markup_radii(markup: Mapping, control_points: list, where: str, coordinate_factor: float) -> np.ndarray:
    """The per-point radius (mm): a "Radius" measurement, else a "radius" on every control point."""
    count = len(control_points)
    for k, measurement in enumerate(markup.get("measurements") or []):
        if not isinstance(measurement, Mapping):
            continue
        title = str(measurement.get("name", "")).strip().lower()
        if not re.fullmatch(r"radius(\s*\(\s*\w+\s*\))?|maximuminscribedsphereradius", title):
            continue
        values = measurement.get("controlPointValues", measurement.get("values"))
        if values is None:
            continue
        try:
            radii = np.array([float(v[0]) if isinstance(v, list | tuple) and len(v) == 1 else float(v) for v in values])
        except (TypeError, ValueError) as err:
            raise VasculatureError(f"{where}: measurements[{k}] ({title!r}) has non-numeric values") from err
        if len(radii) != count:
            raise VasculatureError(
                f"{where}: measurements[{k}] ({title!r}) has {len(radii)} values for {count} control points"
            )
        units = measurement.get("units")
        factor = _unit_factor(units, f"{where}: measurements[{k}]", "units") if units else coordinate_factor
        return radii * factor
    if count and all(isinstance(cp, Mapping) and "radius" in cp for cp in control_points):
        try:
            return np.array([float(cp["radius"]) for cp in control_points]) * coordinate_factor
        except (TypeError, ValueError) as err:
            raise VasculatureError(f"{where}: a control point 'radius' is not a number") from err
    raise VasculatureError(
        f"{where}: no per-point radius; expected a measurement named 'Radius' with 'controlPointValues' "
        f"(one value per control point, {count} here), as Slicer's Extract Centerline writes it"
    )


# --------------------------------------------------------------------------- VTK centerline model
def _import_vtk():
    try:
        from vtkmodules.util.numpy_support import vtk_to_numpy
        from vtkmodules.vtkIOXML import vtkXMLPolyDataReader
    except ImportError as err:
        raise ImportError(
            'reading .vtp centerline models needs the optional VTK package: pip install "thrombonav[vtk]"'
        ) from err
    return vtkXMLPolyDataReader, vtk_to_numpy


def _vtk_error_collector(errors: list[str]):
    """A VTK ErrorEvent observer that records the message (instead of printing it)."""
    from vtkmodules.util.misc import calldata_type
    from vtkmodules.util.vtkConstants import VTK_STRING

    @calldata_type(VTK_STRING)
    def collect(_object, _event, message):
        errors.append(str(message))

    return collect


def _find_array(data, names: Sequence[str]):
    available = {data.GetArrayName(i): i for i in range(data.GetNumberOfArrays()) if data.GetArrayName(i)}
    for wanted in names:
        for present in available:
            if present.lower() == wanted.lower():
                return data.GetAbstractArray(present), present
    return None, sorted(available)


def _read_vtp(path: Path, coordinate_system: str | None, units: str | None) -> tuple[list[Curve], dict]:
    """Read a VTK XML polydata centerline model.

    Accepted structure: polyline (or line) cells only, no polygons; a point-data array "Radius"
    (or VMTK's "MaximumInscribedSphereRadius") in the file's length unit. Each cell is one vessel,
    named by a cell-data string array "Name" (or "VesselName", "Label"), else by a sidecar
    `<file stem>.names.json` holding {"names": [one per line cell, in order]} (optionally with
    "coordinateSystem" and "units"). A vessel may be split over several cells only if they are
    consecutive and each starts where the previous one ends (VTK line pieces); the pieces are
    joined. Cells may share points at bifurcations. Raw `vmtkcenterlines` output, where every
    cell runs from the inlet to one outlet and the trunks overlap, must first be split into
    branches (e.g. `vmtkbranchextractor`) and named: overlapping cells of one name are rejected.
    The frame is the "SPACE" field-data string Slicer writes ("LPS"/"RAS"), else the sidecar's
    "coordinateSystem", else the `coordinate_system` option, else LPS.
    """
    reader_type, vtk_to_numpy = _import_vtk()
    reader = reader_type()
    if not reader.CanReadFile(str(path)):
        raise VasculatureError(f"{path}: not a readable VTK XML PolyData (.vtp) file")
    reader.SetFileName(str(path))
    errors: list[str] = []
    reader.AddObserver("ErrorEvent", _vtk_error_collector(errors))
    reader.Update()
    if errors:
        raise VasculatureError(f"{path}: VTK could not read it: {errors[0].strip()}")
    polydata = reader.GetOutput()
    if polydata is None or polydata.GetNumberOfPoints() == 0:
        raise VasculatureError(f"{path}: the polydata has no points")
    if polydata.GetNumberOfPolys() or polydata.GetNumberOfStrips():
        raise VasculatureError(
            f"{path}: has polygons or strips; expected a centerline model "
            "(polylines with a Radius point array), not a surface"
        )
    line_count = polydata.GetNumberOfLines()
    if line_count == 0:
        raise VasculatureError(f"{path}: has no line cells; a centerline model stores each vessel as a polyline")

    points = vtk_to_numpy(polydata.GetPoints().GetData()).astype(np.float64)
    radius_array, radius_name = _find_array(polydata.GetPointData(), VTP_RADIUS_ARRAYS)
    if radius_array is None:
        raise VasculatureError(
            f"{path}: no radius point array (looked for {', '.join(VTP_RADIUS_ARRAYS)}; "
            f"point arrays present: {', '.join(radius_name) or 'none'})"
        )
    radii = vtk_to_numpy(radius_array).astype(np.float64).reshape(len(points), -1)[:, 0]

    lines = polydata.GetLines()
    offsets = vtk_to_numpy(lines.GetOffsetsArray()).astype(np.int64)
    connectivity = vtk_to_numpy(lines.GetConnectivityArray()).astype(np.int64)
    cells = [connectivity[offsets[j] : offsets[j + 1]] for j in range(line_count)]
    first_line_cell = polydata.GetNumberOfVerts()  # cell data counts vertex cells before lines

    sidecar_path = path.with_name(re.sub(r"\.vtp$", "", path.name, flags=re.IGNORECASE) + ".names.json")
    sidecar = _read_json(sidecar_path) if sidecar_path.exists() else None
    if sidecar is not None and not isinstance(sidecar, Mapping):
        raise VasculatureError(f"{sidecar_path}: expected a JSON object with a 'names' list")
    name_array, _ = _find_array(polydata.GetCellData(), VTP_NAME_ARRAYS)
    if name_array is not None and name_array.IsA("vtkStringArray"):
        names = [name_array.GetValue(first_line_cell + j) for j in range(line_count)]
        name_source = "cell data"
    elif sidecar is not None and "names" in sidecar:
        names = sidecar["names"]
        if not isinstance(names, list) or len(names) != line_count:
            raise VasculatureError(
                f"{sidecar_path}: 'names' must list one vessel name per line cell "
                f"({line_count} in {path.name}), got {len(names) if isinstance(names, list) else names!r}"
            )
        name_source = sidecar_path.name
    else:
        raise VasculatureError(
            f"{path}: vessel names not found; add a cell-data string array "
            f"({' or '.join(VTP_NAME_ARRAYS)}) or a sidecar {sidecar_path.name} with "
            '{"names": [one per line cell]}'
        )

    declared = _vtp_declared_space(polydata)
    sidecar_space = sidecar.get("coordinateSystem") if sidecar else None
    space = declared or (str(sidecar_space).upper() if sidecar_space else None)
    if space is not None and space not in COORDINATE_SYSTEMS:
        raise VasculatureError(f"{path}: coordinateSystem {space!r} is not supported; use LPS or RAS")
    if coordinate_system is not None:
        if space is not None and space != coordinate_system.upper():
            raise VasculatureError(
                f"{path}: the file declares {space} but coordinate_system={coordinate_system!r} was passed"
            )
        space = coordinate_system.upper()
    space = space or "LPS"
    sidecar_units = sidecar.get("units") if sidecar else None
    if units is not None and sidecar_units is not None and sidecar_units != units:
        raise VasculatureError(f"{sidecar_path}: declares units {sidecar_units!r} but units={units!r} was passed")
    unit = units or sidecar_units or "mm"
    factor = _unit_factor(unit, str(sidecar_path if sidecar_units else path), "units")
    points = _frame_to_patient(points * factor, space)
    radii = radii * factor

    curves: list[Curve] = []
    for j, (label, ids) in enumerate(zip(names, cells, strict=True)):
        where = f"{path}: line cell {j} ({label!r}, name from {name_source})"
        vessel = own_vessel_name(str(label))
        if curves and curves[-1].name == vessel:
            previous = curves[-1]
            if np.linalg.norm(previous.points_mm[-1] - points[ids[0]]) <= DUPLICATE_POINT_MM:
                previous.points_mm = np.concatenate([previous.points_mm, points[ids[1:]]])
                previous.radii_mm = np.concatenate([previous.radii_mm, radii[ids[1:]]])
                previous.where += f" + cell {j}"
                continue
            raise VasculatureError(
                f"{where}: continues vessel {vessel!r} of the previous cell but does not start "
                "where it ends; give each vessel one polyline (or consecutive pieces joined end to start)"
            )
        curves.append(Curve(vessel, points[ids], radii[ids], where, str(label).strip(), str(path)))
    return curves, {"coordinate_system": space, "units": unit}


def _vtp_declared_space(polydata) -> str | None:
    field = polydata.GetFieldData()
    array = field.GetAbstractArray("SPACE") if field is not None else None
    if array is None or not array.IsA("vtkStringArray") or array.GetNumberOfValues() < 1:
        return None
    text = array.GetValue(0).upper()
    return "RAS" if "RAS" in text else "LPS" if "LPS" in text else text


# --------------------------------------------------------------------------- tree inference
def _clean_curve(curve: Curve) -> Curve:
    """Validate one curve (naming its file and element) and merge repeated consecutive points."""
    points = np.asarray(curve.points_mm, dtype=np.float64)
    radii = np.asarray(curve.radii_mm, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise VasculatureError(f"{curve.where}: points must have shape (N, 3), got {points.shape}")
    if radii.shape != (len(points),):
        raise VasculatureError(f"{curve.where}: {radii.size} radii for {len(points)} points")
    if not np.all(np.isfinite(points)):
        bad = int(np.argwhere(~np.isfinite(points))[0, 0])
        raise VasculatureError(f"{curve.where}: point {bad} is not finite: {points[bad].tolist()}")
    bad = np.flatnonzero(~(np.isfinite(radii) & (radii > 0.0)))
    if bad.size:
        i = int(bad[0])
        raise VasculatureError(
            f"{curve.where}: radius at point {i} is {float(radii[i])!r}; radii must be finite and > 0 mm"
        )
    if len(points) > 1:
        keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > DUPLICATE_POINT_MM])
        points, radii = points[keep], radii[keep]
    if len(points) < 2:
        raise VasculatureError(f"{curve.where}: needs at least 2 distinct centerline points, got {len(points)}")
    return Curve(curve.name, points, radii, curve.where, curve.label, curve.file)


def _nearest_on_polyline(point: np.ndarray, points: np.ndarray, radii: np.ndarray) -> tuple[float, float]:
    """Distance from `point` to a centerline polyline, and the radius interpolated at the nearest point."""
    a, d = points[:-1], np.diff(points, axis=0)
    t = np.clip(np.einsum("ij,ij->i", point - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    dist = np.linalg.norm(point - (a + t[:, None] * d), axis=1)
    k = int(np.argmin(dist))
    return float(dist[k]), float(radii[k] + t[k] * (radii[k + 1] - radii[k]))


def vasculature_from_curves(
    curves: Sequence[Curve],
    *,
    name: str,
    source: str,
    root: str | None = None,
    metadata: Mapping | None = None,
) -> Vasculature:
    """Infer parents and directions for named centerlines and build a validated `Vasculature`.

    Rule. The root is right_common_femoral (or `root`); it is reversed if its first point touches
    another vessel and its last does not, so that it starts at the femoral access. The tree then
    grows from the root, one vessel at a time, always attaching the vessel whose end lies nearest
    to the tree built so far ("touching" = within ATTACH_TOLERANCE_RADII x the local radius of the
    other centerline). A vessel attaches by its first point if that touches the tree, else by
    its last point, and is then reversed, so every vessel runs away from its origin. Its parent is
    the tree vessel whose centerline is nearest to that point; vessels within half the child's
    radius of the nearest count as tied, and the tie goes to the one nearest the root, so a branch
    that starts where its parent ends and a sibling begins (ICA and ECA at the carotid
    bifurcation) hangs from the parent, not the sibling. Only vessels already in the tree can be
    parents, so a vessel never hangs from its own descendants. Vessels that never touch the tree
    are reported as disconnected (with a hint when the curve would touch in cm or m).

    Extra vessels (names outside `VESSEL_NAMES`) take part like any other and follow the
    canonical vessels in the result. Each vessel has one parent, so a junction that closes a cycle
    (a vertebral ending where the other vertebral and the basilar meet) is not an edge: this is
    the one place it is left out of the route graph; `pathfinder.cycle_junctions` finds it, a
    `UserWarning` names it and `metadata["cycle_junctions"]` records it. The lumen there stays
    wall. `arch_type` and `branching` are measured (`Vasculature.measured_arch_type`,
    `measured_branching`) where the named vessels allow it, else None with the reason in
    `metadata["descriptors"]["why_not"]`; `metadata["curves"]` maps each vessel to its curve(s).
    """
    cleaned: dict[str, Curve] = {}
    for curve in curves:
        if curve.name in cleaned:
            raise VasculatureError(
                f"{source}: duplicated vessel {curve.name!r}: in {cleaned[curve.name].where} "
                f"and in {curve.where}; to merge pieces of one vessel, map each of them to it in a "
                "label map (names=...)"
            )
        cleaned[curve.name] = _clean_curve(curve)
    if not cleaned:
        raise VasculatureError(f"{source}: no vessel centerlines found")
    if root is not None:
        root_name = root if root in cleaned else canonical_vessel_name(root, f"{source}: option root")
        if root_name not in cleaned:
            raise VasculatureError(f"{source}: root {root!r} is not among the vessels ({', '.join(cleaned)})")
    elif "right_common_femoral" in cleaned:
        root_name = "right_common_femoral"
    else:
        raise VasculatureError(
            f"{source}: no right_common_femoral (the femoral access, root of the graph) among the vessels "
            f"({', '.join(cleaned)}); pass root=<vessel> to start the graph elsewhere"
        )

    names = list(cleaned)
    # nearest[(v, end, u)] = (distance mm, radius of u there) for v's first (0) / last (1) point.
    nearest = {
        (v, end, u): _nearest_on_polyline(
            cleaned[v].points_mm[0 if end == 0 else -1], cleaned[u].points_mm, cleaned[u].radii_mm
        )
        for v in names
        for end in (0, 1)
        for u in names
        if u != v
    }

    def touches(v: str, end: int, u: str) -> bool:
        dist, radius = nearest[(v, end, u)]
        return dist <= ATTACH_TOLERANCE_RADII * radius + 1e-6

    reversed_names: list[str] = []

    def reverse(v: str) -> None:
        c = cleaned[v]
        cleaned[v] = Curve(v, c.points_mm[::-1].copy(), c.radii_mm[::-1].copy(), c.where, c.label, c.file)
        for u in names:
            if u != v:
                nearest[(v, 0, u)], nearest[(v, 1, u)] = nearest[(v, 1, u)], nearest[(v, 0, u)]
        reversed_names.append(v)

    others = [u for u in names if u != root_name]
    if any(touches(root_name, 0, u) for u in others) and not any(touches(root_name, 1, u) for u in others):
        reverse(root_name)

    parents: dict[str, str | None] = {root_name: None}
    depth = {root_name: 0}
    while len(parents) < len(names):
        best = None  # (gap, vessel, end)
        for v in names:
            if v in parents:
                continue
            for end in (0, 1):
                gaps = [nearest[(v, end, u)][0] for u in parents if touches(v, end, u)]
                if gaps:
                    if best is None or min(gaps) < best[0]:
                        best = (min(gaps), v, end)
                    break  # the first point wins when it touches
        if best is None:
            lines = []
            for v in (n for n in names if n not in parents):
                dist, u = min((nearest[(v, e, u)][0], u) for e in (0, 1) for u in parents)
                lines.append(
                    f"{v!r} ({cleaned[v].where}) is {dist:.2f} mm from {u!r}{_unit_hint(cleaned[v], cleaned, parents)}"
                )
            raise VasculatureError(
                f"{source}: disconnected vessels (no end within {ATTACH_TOLERANCE_RADII:g} lumen radius of "
                f"the tree grown from {root_name!r}): " + "; ".join(lines)
            )
        gap, v, end = best
        if end == 1:
            reverse(v)
        tie = gap + 0.5 * float(cleaned[v].radii_mm[0])
        tied = [u for u in parents if touches(v, 0, u) and nearest[(v, 0, u)][0] <= tie]
        parent = min(tied, key=lambda u: (depth[u], nearest[(v, 0, u)][0]))
        parents[v] = parent
        depth[v] = depth[parent] + 1

    order = [n for n in VESSEL_NAMES if n in cleaned] + [n for n in names if is_extra_vessel(n)]
    vessels = {n: Vessel(n, cleaned[n].points_mm, cleaned[n].radii_mm, parents[n]) for n in order}
    info = dict(metadata or {})
    info["reversed_vessels"] = sorted(reversed_names)
    info["curves"] = {n: cleaned[n].label or n for n in order}
    vasculature = Vasculature(name=name, vessels=vessels, metadata=info, source=source)

    # The one place a cycle is cut: each vessel has one parent, so a second junction (a vertebral
    # ending in the basilar that the other vertebral feeds) is not an edge of the route graph.
    # Its lumen stays (both vessels are walls); it is named in a warning and in the metadata.
    junctions = cycle_junctions(vasculature)
    for junction in junctions:
        warnings.warn(
            f"{source}: the junction where {junction['vessel']!r} ({junction['end']} point) meets "
            f"{', '.join(map(repr, junction['touches']))} closes a cycle; it is kept as wall but left out of the route "
            f"graph (paths between them go {junction['path_mm']:.0f} mm around the tree instead of "
            f"{junction['gap_mm']:.1f} mm across)",
            stacklevel=2,
        )
    info["cycle_junctions"] = junctions

    # Descriptors, measured where the named vessels allow it; otherwise None and the reason.
    why_not = {}
    if (reason := vasculature.why_no_elevation_ratio()) is None:
        vasculature.arch_type = vasculature.measured_arch_type()
    else:
        why_not["arch_type"] = reason
    if (reason := vasculature.why_no_branching()) is None:
        vasculature.branching = vasculature.measured_branching()
    else:
        why_not["branching"] = reason
    info["descriptors"] = {"arch_type": "measured", "branching": "measured", "why_not": why_not}
    return vasculature


def _unit_hint(curve: Curve, cleaned: Mapping[str, Curve], tree: Iterable[str]) -> str:
    """A hint when the curve would touch the tree were it in another unit (cm or m written as mm)."""
    for unit, factor in (("cm", 10.0), ("m", 1000.0), ("um", 1e-3)):
        for end in (0, -1):
            point = curve.points_mm[end] * factor
            for u in tree:
                dist, radius = _nearest_on_polyline(point, cleaned[u].points_mm, cleaned[u].radii_mm)
                if dist <= ATTACH_TOLERANCE_RADII * radius:
                    return (
                        f" (x{factor:g} it would touch {u!r}: the curve looks like {unit} while its file "
                        f"declares mm; set coordinateUnits to {unit!r})"
                    )
    return ""
