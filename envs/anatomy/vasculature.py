"""The vessel graph: named centerline polylines with a lumen radius per point.

A `Vasculature` is the static description of one patient's arteries, in millimetres, in the
patient frame used by stEVE: +z cranial, +x patient-left, -y anterior.

Topology. Every vessel but one (the root) has a `parent`; its first centerline point lies on
the parent's centerline (at `attach_index`, the nearest parent point). Vessels are directed
the way a device travels them from the femoral access: the root is the right common femoral
artery, the aorta runs from the iliac bifurcation up and over the arch, and every branch runs
away from its origin. Path lengths and routes are computed on the undirected graph, so the
direction only fixes where each vessel attaches.

The class holds geometry and validation only. Distances, meshes and paths are computed by
their own modules (`sdf`, `mesh`, `pathfinder`) and offered here as conveniences.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from envs.io_utils import atomic_write_text

FORMAT_NAME = "thrombonav.vasculature"
FORMAT_VERSION = 1

#: Canonical vessel names and what they are: the clinical vocabulary that tasks, descriptors and
#: aliases use. A vasculature may hold further "extra" vessels (any other name, e.g. a basilar or
#: an intracranial branch from an imported export): they are walls and part of the route graph,
#: but no task starts or ends in them and no descriptor reads them.
VESSEL_DESCRIPTIONS: dict[str, str] = {
    "right_common_femoral": "right common femoral artery (the access vessel, root of the graph)",
    "right_external_iliac": "right external iliac artery",
    "right_common_iliac": "right common iliac artery, up to the aortic bifurcation",
    "left_common_iliac": "left common iliac artery, from the aortic bifurcation",
    "left_external_iliac": "left external iliac artery",
    "left_common_femoral": "left common femoral artery",
    "abdominal_aorta": "abdominal aorta, from the aortic bifurcation to the diaphragm",
    "descending_thoracic_aorta": "descending thoracic aorta, from the diaphragm to the isthmus",
    "aortic_arch": "aortic arch, from the isthmus over the top to the ascending aorta",
    "ascending_aorta": "ascending aorta, from the arch down to the aortic root",
    "brachiocephalic_trunk": "brachiocephalic trunk (BCT)",
    "right_subclavian": "right subclavian artery",
    "right_common_carotid": "right common carotid artery (RCCA)",
    "left_common_carotid": "left common carotid artery (LCCA)",
    "left_subclavian": "left subclavian artery (LSA)",
    "right_internal_carotid": "right internal carotid artery (ICA)",
    "right_external_carotid": "right external carotid artery (ECA)",
    "left_internal_carotid": "left internal carotid artery (ICA)",
    "left_external_carotid": "left external carotid artery (ECA)",
    "right_vertebral": "right vertebral artery",
    "left_vertebral": "left vertebral artery",
}
VESSEL_NAMES: tuple[str, ...] = tuple(VESSEL_DESCRIPTIONS)
ARCH_TYPES: tuple[str, ...] = ("I", "II", "III")
BRANCHING_PATTERNS: tuple[str, ...] = ("normal", "bovine")

#: A child's first point may sit at most this far outside its parent's lumen (in parent radii).
ATTACH_TOLERANCE_RADII = 1.0


class VasculatureError(ValueError):
    """A vasculature description is invalid; the message names the source and the element."""


@dataclass(frozen=True)
class Vessel:
    """One named artery: a centerline polyline (N, 3) mm with a lumen radius (N,) mm per point."""

    name: str
    points_mm: np.ndarray
    radii_mm: np.ndarray
    parent: str | None = None

    @property
    def segment_lengths_mm(self) -> np.ndarray:
        return np.linalg.norm(np.diff(self.points_mm, axis=0), axis=1)

    @property
    def arc_length_mm(self) -> np.ndarray:
        """Cumulative arc length at each point, starting at 0."""
        return np.concatenate([[0.0], np.cumsum(self.segment_lengths_mm)])

    @property
    def length_mm(self) -> float:
        return float(self.segment_lengths_mm.sum())

    def point_at(self, arc_mm: float) -> tuple[np.ndarray, float]:
        """The centerline point and radius at arc length `arc_mm` (clamped to the vessel)."""
        s = self.arc_length_mm
        arc = float(np.clip(arc_mm, 0.0, s[-1]))
        point = np.array([np.interp(arc, s, self.points_mm[:, k]) for k in range(3)])
        return point, float(np.interp(arc, s, self.radii_mm))


def _squashed(name: str) -> str:
    return "".join(c for c in name.lower() if c.isalnum())


_SQUASHED_CANONICAL = {_squashed(n): n for n in VESSEL_NAMES}
#: Longest extra-vessel name accepted (Slicer's default names are ~25 characters).
EXTRA_NAME_MAX_CHARS = 120


def is_extra_vessel(name: str) -> bool:
    """True for a vessel outside the canonical vocabulary `VESSEL_NAMES`."""
    return name not in VESSEL_DESCRIPTIONS


def _check_vessel_name(name: object, source: str) -> None:
    """Canonical names pass; an extra name must be printable text that is not a misspelt canonical name."""
    if not isinstance(name, str) or not name.strip() or name != name.strip():
        raise VasculatureError(
            f"{source}: vessel name {name!r} is invalid; names are non-empty strings without "
            f"leading or trailing spaces (canonical: {', '.join(VESSEL_NAMES)}; any other is an extra vessel)"
        )
    if name in VESSEL_DESCRIPTIONS:
        return
    if len(name) > EXTRA_NAME_MAX_CHARS or not name.isprintable():
        raise VasculatureError(
            f"{source}: extra vessel name {name[:40]!r} is invalid; it must be printable and at most "
            f"{EXTRA_NAME_MAX_CHARS} characters"
        )
    canonical = _SQUASHED_CANONICAL.get(_squashed(name))
    if canonical is not None:
        raise VasculatureError(
            f"{source}: vessel name {name!r} is a misspelling of the canonical {canonical!r}; "
            "write the canonical name (loaders accept aliases and map them)"
        )


def _validate_vessel(vessel: Vessel, source: str) -> Vessel:
    where = f"{source}: vessel {vessel.name!r}"
    _check_vessel_name(vessel.name, source)
    points = np.asarray(vessel.points_mm, dtype=np.float64)
    radii = np.asarray(vessel.radii_mm, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise VasculatureError(f"{where}: points must have shape (N, 3), got {points.shape}")
    if len(points) < 2:
        raise VasculatureError(f"{where}: needs at least 2 centerline points, got {len(points)}")
    if radii.shape != (len(points),):
        raise VasculatureError(f"{where}: {radii.shape[0] if radii.ndim else 0} radii for {len(points)} points")
    if not np.all(np.isfinite(points)):
        bad = int(np.argwhere(~np.isfinite(points))[0, 0])
        raise VasculatureError(f"{where}: point {bad} is not finite: {points[bad].tolist()}")
    bad_radius = np.flatnonzero(~(radii > 0.0))  # catches NaN too
    if bad_radius.size:
        i = int(bad_radius[0])
        raise VasculatureError(f"{where}: radius at point {i} is {radii[i]!r}; radii must be finite and > 0 mm")
    if not np.all(np.isfinite(radii)):
        i = int(np.flatnonzero(~np.isfinite(radii))[0])
        raise VasculatureError(f"{where}: radius at point {i} is {radii[i]!r}; radii must be finite and > 0 mm")
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    if np.any(seg <= 1e-9):
        i = int(np.flatnonzero(seg <= 1e-9)[0])
        raise VasculatureError(f"{where}: points {i} and {i + 1} coincide; centerline points must be distinct")
    return Vessel(vessel.name, points, radii, vessel.parent)


def _nearest_point_index(points: np.ndarray, query: np.ndarray) -> int:
    return int(np.argmin(np.linalg.norm(points - query, axis=1)))


@dataclass
class Vasculature:
    """A validated vessel graph plus its clinical descriptors.

    `arch_type` and `branching` are what the generator (or the user) declares; the measured
    elevation ratio is available from `elevation_ratio()` so the two can be checked.

    `wall_mesh`, if set, is a lumen surface mesh (STL, OBJ, PLY or VTP; same frame and units as the
    centerlines) whose surface is the vessel wall; without it the wall is the centerlines' tubes.
    A patient file stores it relative to the file's own folder.
    """

    name: str
    vessels: dict[str, Vessel]
    arch_type: str | None = None
    branching: str | None = None
    metadata: dict = field(default_factory=dict)
    source: str = "<memory>"
    wall_mesh: Path | None = None

    def __post_init__(self) -> None:
        if self.wall_mesh is not None:
            self.wall_mesh = Path(self.wall_mesh)
            if not self.wall_mesh.is_file():
                raise VasculatureError(f"{self.source}: wall_mesh {str(self.wall_mesh)!r} is not a file")
        self.vessels = {name: _validate_vessel(v, self.source) for name, v in self.vessels.items()}
        if self.arch_type is not None and self.arch_type not in ARCH_TYPES:
            raise VasculatureError(f"{self.source}: arch_type {self.arch_type!r} is not one of {ARCH_TYPES}")
        if self.branching is not None and self.branching not in BRANCHING_PATTERNS:
            raise VasculatureError(f"{self.source}: branching {self.branching!r} is not one of {BRANCHING_PATTERNS}")
        self._check_topology()

    # ----------------------------------------------------------------- topology
    def _check_topology(self) -> None:
        roots = [v.name for v in self.vessels.values() if v.parent is None]
        if len(roots) != 1:
            raise VasculatureError(
                f"{self.source}: exactly one vessel must have no parent (the root); found {roots or 'none'}"
            )
        self.attach_index: dict[str, int] = {}
        for vessel in self.vessels.values():
            if vessel.parent is None:
                continue
            if vessel.parent not in self.vessels:
                raise VasculatureError(
                    f"{self.source}: vessel {vessel.name!r} names parent {vessel.parent!r}, "
                    f"which is not in this vasculature (vessels: {', '.join(self.vessels)})"
                )
            parent = self.vessels[vessel.parent]
            k = _nearest_point_index(parent.points_mm, vessel.points_mm[0])
            gap = float(np.linalg.norm(parent.points_mm[k] - vessel.points_mm[0]))
            limit = ATTACH_TOLERANCE_RADII * float(parent.radii_mm[k]) + 1e-6
            if gap > limit:
                raise VasculatureError(
                    f"{self.source}: vessel {vessel.name!r} is disconnected: its first point is "
                    f"{gap:.2f} mm from parent {parent.name!r} (at most {limit:.2f} mm allowed)"
                )
            self.attach_index[vessel.name] = k
        # Cycles: walking parents from any vessel must reach the root.
        for name in self.vessels:
            seen = set()
            while name is not None:
                if name in seen:
                    raise VasculatureError(f"{self.source}: parent links form a cycle through {name!r}")
                seen.add(name)
                name = self.vessels[name].parent

    @property
    def vessel_names(self) -> list[str]:
        return list(self.vessels)

    @property
    def extra_vessels(self) -> list[str]:
        """Vessels outside the canonical vocabulary, in order (walls and routes, never task ends)."""
        return [n for n in self.vessels if is_extra_vessel(n)]

    @property
    def root(self) -> str:
        return next(v.name for v in self.vessels.values() if v.parent is None)

    def children(self, name: str) -> list[str]:
        return [v.name for v in self.vessels.values() if v.parent == name]

    def has(self, *names: str) -> bool:
        return all(n in self.vessels for n in names)

    def ancestry(self, name: str) -> list[str]:
        """Vessel names from `name` up to the root, inclusive."""
        chain = []
        while name is not None:
            chain.append(name)
            name = self.vessels[name].parent
        return chain

    def route_points(self, start: str, end: str) -> np.ndarray:
        """The centerline from the first point of `start` to the last point of `end`.

        `end` must descend from `start` (like ICA from CCA); the route follows `start` up to
        the attach point of the next vessel on the way, then that vessel, and so on.
        """
        chain = self.ancestry(end)
        if start not in chain:
            raise VasculatureError(f"{self.source}: {end!r} does not branch off {start!r}")
        chain = chain[: chain.index(start) + 1][::-1]  # start ... end
        pieces = []
        for here, nxt in zip(chain[:-1], chain[1:], strict=True):
            k = self.attach_index[nxt]
            pieces.append(self.vessels[here].points_mm[: k + 1])
        pieces.append(self.vessels[end].points_mm)
        # Drop a duplicated junction point where a child starts on its parent's point.
        route = [pieces[0]]
        for piece in pieces[1:]:
            if np.linalg.norm(route[-1][-1] - piece[0]) < 1e-9:
                piece = piece[1:]
            if len(piece):  # a one-point piece (child attached at index 0) may vanish entirely
                route.append(piece)
        return np.concatenate(route)

    # ----------------------------------------------------------------- descriptors
    def named_ancestor(self, name: str) -> str | None:
        """The nearest canonical vessel above `name` (extra vessels in between are skipped)."""
        parent = self.vessels[name].parent
        while parent is not None and is_extra_vessel(parent):
            parent = self.vessels[parent].parent
        return parent

    def why_no_tortuosity(self, side: str) -> str | None:
        """Why `tortuosity(side)` cannot be measured here, or None when it can."""
        if side not in ("right", "left"):
            raise ValueError(f"side must be 'right' or 'left', got {side!r}")
        cca, ica = f"{side}_common_carotid", f"{side}_internal_carotid"
        missing = [n for n in (cca, ica) if n not in self.vessels]
        if missing:
            return f"needs {' and '.join(missing)}, which {'is' if len(missing) == 1 else 'are'} not named"
        if cca not in self.ancestry(ica):
            return f"{ica} does not branch off {cca} (its ancestry: {' <- '.join(self.ancestry(ica))})"
        return None

    def tortuosity(self, side: str) -> float:
        """Carotid tortuosity by the distance metric (Bullitt et al. 2003).

        Measured along the CCA -> ICA route of `side` ("right" or "left"): from the CCA origin
        (its first centerline point) to the ICA's last centerline point, as the route's arc
        length divided by the straight distance between those two end points. Extra vessels
        between the two (an unnamed piece of the ICA) are part of the route.
        """
        reason = self.why_no_tortuosity(side)
        if reason is not None:
            raise VasculatureError(f"{self.source}: tortuosity({side!r}) {reason}")
        route = self.route_points(f"{side}_common_carotid", f"{side}_internal_carotid")
        arc = float(np.linalg.norm(np.diff(route, axis=0), axis=1).sum())
        chord = float(np.linalg.norm(route[-1] - route[0]))
        return arc / chord

    def why_no_elevation_ratio(self) -> str | None:
        """Why `elevation_ratio()` cannot be measured here, or None when it can."""
        needed = ("aortic_arch", "brachiocephalic_trunk", "left_common_carotid")
        missing = [n for n in needed if n not in self.vessels]
        if missing:
            return f"needs {', '.join(missing)} named (the arch, the BCT origin and the LCCA diameter)"
        if self.vessels["brachiocephalic_trunk"].parent != "aortic_arch":
            return (
                "the brachiocephalic_trunk does not arise from the aortic_arch "
                f"(its parent is {self.vessels['brachiocephalic_trunk'].parent!r})"
            )
        return None

    def elevation_ratio(self) -> float:
        """Arch elevation: height of the BCT origin below the top of the arch, in LCCA diameters.

        The top of the arch is the highest point of its outer wall (max of z + r over the arch
        centerline). The BCT origin is where the BCT centerline leaves the arch lumen (the sphere
        of the arch radius around the attach point), interpolated along the crossing segment so
        the ratio does not depend on the point spacing. The LCCA diameter is taken at its origin.
        Type I < 1, type II 1-2, type III > 2 (Madhwal 2008). Needs the arch, a BCT arising from
        it and the LCCA (`why_no_elevation_ratio` says what is missing).
        """
        reason = self.why_no_elevation_ratio()
        if reason is not None:
            raise VasculatureError(f"{self.source}: the elevation ratio {reason}")
        arch = self.vessels["aortic_arch"]
        bct = self.vessels["brachiocephalic_trunk"]
        lcca = self.vessels["left_common_carotid"]
        top = float(np.max(arch.points_mm[:, 2] + arch.radii_mm))
        k = self.attach_index["brachiocephalic_trunk"]
        center, radius = arch.points_mm[k], float(arch.radii_mm[k])
        outside = np.linalg.norm(bct.points_mm - center, axis=1) >= radius
        i = int(np.argmax(outside)) if outside.any() else len(bct.points_mm) - 1
        origin_z = float(bct.points_mm[i, 2])
        if outside.any() and i > 0:
            # Solve |a + t (b - a) - center| = radius for t in [0, 1] on the crossing segment.
            a, b = bct.points_mm[i - 1] - center, bct.points_mm[i] - center
            d = b - a
            qa, qb, qc = float(d @ d), 2.0 * float(a @ d), float(a @ a) - radius * radius
            t = (-qb + math.sqrt(max(qb * qb - 4.0 * qa * qc, 0.0))) / (2.0 * qa)
            origin_z = float(center[2] + a[2] + min(max(t, 0.0), 1.0) * d[2])
        return (top - origin_z) / (2.0 * float(lcca.radii_mm[0]))

    def measured_arch_type(self) -> str:
        ratio = self.elevation_ratio()
        return "I" if ratio < 1.0 else ("II" if ratio <= 2.0 else "III")

    def why_no_branching(self) -> str | None:
        """Why `measured_branching()` cannot be measured here, or None when it can."""
        needed = ("aortic_arch", "brachiocephalic_trunk", "left_common_carotid")
        missing = [n for n in needed if n not in self.vessels]
        if missing:
            return f"needs {', '.join(missing)} named (the LCCA origin on the arch or on the BCT)"
        origin = self.named_ancestor("left_common_carotid")
        if origin not in ("aortic_arch", "brachiocephalic_trunk"):
            return (
                "the left_common_carotid arises from neither the aortic_arch nor the brachiocephalic_trunk "
                f"(nearest named vessel above it: {origin!r})"
            )
        return None

    def measured_branching(self) -> str:
        """The arch branching pattern read from the tree: "bovine" when the left common carotid
        arises from the brachiocephalic trunk (the common origin of Layton et al., AJNR 2006),
        "normal" when it arises from the arch itself. Extra vessels between count as the
        vessel above them (a piece of the BCT left unnamed)."""
        reason = self.why_no_branching()
        if reason is not None:
            raise VasculatureError(f"{self.source}: the branching pattern {reason}")
        return "bovine" if self.named_ancestor("left_common_carotid") == "brachiocephalic_trunk" else "normal"

    def statistics(self) -> dict:
        """The clinical descriptors as measured, each with the reason when it cannot be.

        Keys: arch_type and elevation_ratio (measured), declared_arch_type, branching (measured),
        declared_branching, right_tortuosity, left_tortuosity, why_not ({descriptor: reason}
        for every descriptor that is None), vessels (name, parent, extra, length_mm,
        radius_min_mm, radius_max_mm per vessel), extra_vessels, cycle_junctions (from
        metadata, recorded by the loader) and total_centerline_length_mm.
        """
        why_not: dict[str, str] = {}
        reason = self.why_no_elevation_ratio()
        ratio = None if reason else self.elevation_ratio()
        if reason:
            why_not["arch_type"] = why_not["elevation_ratio"] = reason
        branching_reason = self.why_no_branching()
        if branching_reason:
            why_not["branching"] = branching_reason
        tortuosity = {}
        for side in ("right", "left"):
            side_reason = self.why_no_tortuosity(side)
            tortuosity[side] = None if side_reason else self.tortuosity(side)
            if side_reason:
                why_not[f"{side}_tortuosity"] = side_reason
        arch = None if ratio is None else ("I" if ratio < 1.0 else ("II" if ratio <= 2.0 else "III"))
        return {
            "arch_type": arch,
            "elevation_ratio": ratio,
            "declared_arch_type": self.arch_type,
            "branching": None if branching_reason else self.measured_branching(),
            "declared_branching": self.branching,
            "right_tortuosity": tortuosity["right"],
            "left_tortuosity": tortuosity["left"],
            "why_not": why_not,
            "vessels": [
                {
                    "name": v.name,
                    "parent": v.parent,
                    "extra": is_extra_vessel(v.name),
                    "length_mm": v.length_mm,
                    "radius_min_mm": float(v.radii_mm.min()),
                    "radius_max_mm": float(v.radii_mm.max()),
                }
                for v in self.vessels.values()
            ],
            "extra_vessels": self.extra_vessels,
            "cycle_junctions": list(self.metadata.get("cycle_junctions", [])),
            "total_centerline_length_mm": self.total_centerline_length_mm(),
        }

    def total_centerline_length_mm(self) -> float:
        return float(sum(v.length_mm for v in self.vessels.values()))

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box of the centerlines inflated by their radii.

        A wall mesh may reach past it; `envs.anatomy.mesh_walls.lumen_bounds_mm` covers both
        (the data class does not read the mesh, so that it imports none of its consumers).
        """
        pts = np.concatenate([v.points_mm for v in self.vessels.values()])
        rad = np.concatenate([v.radii_mm for v in self.vessels.values()])
        return (pts - rad[:, None]).min(axis=0), (pts + rad[:, None]).max(axis=0)

    # ----------------------------------------------------------------- serialisation
    def to_dict(self, relative_to: Path | None = None) -> dict:
        """Plain data; `wall_mesh` is written relative to `relative_to` (a patient file's folder)."""
        mesh = None
        if self.wall_mesh is not None:
            mesh = self.wall_mesh.resolve()
            if relative_to is not None:
                mesh = Path(os.path.relpath(mesh, Path(relative_to).resolve()))
            mesh = mesh.as_posix()
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "name": self.name,
            "arch_type": self.arch_type,
            "branching": self.branching,
            "metadata": self.metadata,
            **({"wall_mesh": mesh} if mesh is not None else {}),
            "vessels": [
                {
                    "name": v.name,
                    "parent": v.parent,
                    "points_mm": np.round(v.points_mm, 4).tolist(),
                    "radii_mm": np.round(v.radii_mm, 4).tolist(),
                }
                for v in self.vessels.values()
            ],
        }

    def save_json(self, path: str | Path) -> None:
        """Write atomically: a crash never leaves a half-written patient file."""
        path = Path(path)
        atomic_write_text(path, json.dumps(self.to_dict(relative_to=path.parent), indent=1) + "\n")

    @classmethod
    def from_dict(cls, data: Mapping, source: str = "<dict>") -> Vasculature:
        if not isinstance(data, Mapping):
            raise VasculatureError(f"{source}: expected a JSON object at the top level")
        if data.get("format") != FORMAT_NAME:
            raise VasculatureError(f"{source}: 'format' is {data.get('format')!r}, expected {FORMAT_NAME!r}")
        if data.get("version") != FORMAT_VERSION:
            raise VasculatureError(
                f"{source}: version {data.get('version')!r} is not supported (this reader knows {FORMAT_VERSION})"
            )
        raw_vessels = data.get("vessels")
        if not isinstance(raw_vessels, list) or not raw_vessels:
            raise VasculatureError(f"{source}: 'vessels' must be a non-empty list")
        vessels: dict[str, Vessel] = {}
        for i, raw in enumerate(raw_vessels):
            for key in ("name", "points_mm", "radii_mm"):
                if key not in raw:
                    raise VasculatureError(f"{source}: vessels[{i}] has no {key!r}")
            name = raw["name"]
            if name in vessels:
                raise VasculatureError(f"{source}: vessel {name!r} appears twice")
            try:
                points = np.asarray(raw["points_mm"], dtype=np.float64)
                radii = np.asarray(raw["radii_mm"], dtype=np.float64)
            except (TypeError, ValueError) as err:
                raise VasculatureError(f"{source}: vessel {name!r} has non-numeric points or radii") from err
            vessels[name] = Vessel(name, points, radii, raw.get("parent"))
        mesh = data.get("wall_mesh")
        if mesh is not None:
            if not isinstance(mesh, str) or not mesh:
                raise VasculatureError(f"{source}: 'wall_mesh' must be a file path, got {mesh!r}")
            mesh = Path(mesh) if Path(mesh).is_absolute() or source.startswith("<") else Path(source).parent / mesh
        return cls(
            name=str(data.get("name", Path(source).stem)),
            vessels=vessels,
            arch_type=data.get("arch_type"),
            branching=data.get("branching"),
            metadata=dict(data.get("metadata") or {}),
            source=source,
            wall_mesh=mesh,
        )

    @classmethod
    def load_json(cls, path: str | Path) -> Vasculature:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise VasculatureError(f"{path}: not valid JSON ({err})") from err
        return cls.from_dict(data, source=str(path))

    def scaled(self, width: float, height: float) -> Vasculature:
        """A copy scaled like the paper's augmentation: x, y and radii by `width`, z by `height`.

        The simulator applies the same scaling inside its kernels without copying; this is the
        reference it is checked against. A patient with a `wall_mesh` cannot be copied this way
        (its wall is a file, scaled in the kernels as the affine image of the mesh; see
        `envs.anatomy.mesh_walls`), so it raises `VasculatureError`.
        """
        if self.wall_mesh is not None:
            raise VasculatureError(
                f"{self.source}: Vasculature.scaled cannot scale the wall mesh {str(self.wall_mesh)!r}; valid: "
                "a patient without wall_mesh. Mesh walls are scaled in the kernels (kernels.sdf.mesh_sdf_eval); "
                "scale the mesh vertices by (width, width, height) for a reference"
            )
        factors = np.array([width, width, height])
        vessels = {n: Vessel(n, v.points_mm * factors, v.radii_mm * width, v.parent) for n, v in self.vessels.items()}
        return Vasculature(
            self.name, vessels, self.arch_type, self.branching, dict(self.metadata), self.source, self.wall_mesh
        )


def polyline_length(points: Iterable) -> float:
    pts = np.asarray(points, dtype=np.float64)
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def angle_between_deg(u: np.ndarray, v: np.ndarray) -> float:
    cos = float(np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v)))
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))
