"""Clip a patient's centerlines to its lumen mesh (`load_vasculature(..., clip_to_mesh=True)`).

Centerlines and collision meshes usually come from different segmentations: the mesh is
smoothed, decimated and trimmed, so distal centerlines run on past its capped outlets, and the
enclosure check (`envs.anatomy.mesh_walls.check_encloses`) refuses the patient. Clipping is the
reviewable way out (issue 31):

- A distal end (a vessel with no children) that leaves the mesh for good is cut where it last
  lies `margin_mm` inside the wall, so a device that follows it to its end stays clear of the cap.
  The margin is the largest device radius (the guide catheter, `kernels.devices`) plus the
  enclosure tolerance (`ENCLOSURE_TOLERANCE_MM`, the contact tolerance of the check).
- An unnamed extra vessel with no children that lies mostly outside (`DROP_OUTSIDE_FRACTION`)
  is dropped.
- Anything else outside the mesh (a vessel leaving it in its middle, or a vessel with children)
  is misregistration, not trimming: it is refused, naming the vessel and the arc.

Every change is returned, printed by the caller and recorded in the patient's metadata under
`clip_to_mesh`. A task whose start or target vessel was clipped is checked again
(`envs.tasks.tasks.Task.check`); one whose window no longer fits is refused by name.
"""

from __future__ import annotations

import numpy as np

from envs.anatomy.field_data import LumenMesh
from envs.anatomy.mesh_walls import ENCLOSURE_TOLERANCE_MM, centerline_samples, mesh_signed_distance
from envs.anatomy.vasculature import Vasculature, VasculatureError, Vessel, is_extra_vessel
from kernels.devices import guidewire_035, neuron_max_088

#: An unnamed extra vessel with at least this fraction of its centerline outside the mesh is dropped.
DROP_OUTSIDE_FRACTION = 0.5
#: A clipped vessel must keep at least this much centerline, mm.
MIN_CLIPPED_LENGTH_MM = 2.0


def default_margin_mm() -> float:
    """Largest outer radius of the default devices plus the enclosure tolerance, mm (1.52 mm)."""
    radius = max(device.outer_radius_mm for device in (neuron_max_088(), guidewire_035()))
    return radius + ENCLOSURE_TOLERANCE_MM


def clip_to_mesh(
    vasculature: Vasculature, lumen: LumenMesh, *, margin_mm: float | None = None, tasks=None, device=None
) -> tuple[Vasculature, list[dict]]:
    """The vasculature clipped to `lumen` and the changes made, one dict per vessel changed.

    A change is {"vessel", "action": "clipped", "removed_mm", "length_mm"} or {"vessel",
    "action": "dropped", "outside_fraction", "length_mm"} (the length before). `tasks` (default:
    the shipped tasks, `envs.tasks.tasks.TASKS`) are checked on the result where they use a
    changed vessel. Raises `VasculatureError` naming the vessel for a centerline that leaves the
    mesh other than at a distal end, and naming the task for a task that no longer fits.
    """
    margin = default_margin_mm() if margin_mm is None else float(margin_mm)
    if not (np.isfinite(margin) and margin >= 0.0):
        raise ValueError(f"margin_mm {margin_mm!r} must be a finite distance >= 0 mm")
    points, owner, arcs = centerline_samples(vasculature)
    distance = mesh_signed_distance(lumen, points, device=device)
    outside = distance > ENCLOSURE_TOLERANCE_MM
    vessels: dict[str, Vessel] = {}
    changes: list[dict] = []
    for k, (name, vessel) in enumerate(vasculature.vessels.items()):
        mine = owner == k
        out, arc, depth = outside[mine], arcs[mine], distance[mine]
        length = float(vessel.length_mm)
        leaf = not vasculature.children(name)
        if not out.any():
            vessels[name] = vessel
        elif leaf and is_extra_vessel(name) and out.mean() >= DROP_OUTSIDE_FRACTION:
            changes.append(
                {"vessel": name, "action": "dropped", "outside_fraction": round(float(out.mean()), 3),
                 "length_mm": round(length, 2)}
            )
        else:
            first_out = int(np.flatnonzero(out)[0])
            if not leaf or not out[first_out:].all():
                where = "a vessel with branches" if not leaf else "not at its distal end"
                raise VasculatureError(
                    f"{vasculature.source}: clip to mesh: vessel {name!r} leaves the mesh {lumen.source} at arc "
                    f"{arc[first_out]:.1f} mm of {length:.1f} mm, {where}; that is misregistration, not "
                    "trimming (valid: only distal ends may run past the mesh): check the frame and units"
                )
            safe = np.flatnonzero(depth[:first_out] <= -margin)
            cut = float(arc[safe[-1]]) if len(safe) else 0.0
            if cut < MIN_CLIPPED_LENGTH_MM:
                raise VasculatureError(
                    f"{vasculature.source}: clip to mesh: vessel {name!r} would keep {cut:.1f} mm of {length:.1f} mm "
                    f"{margin:.2f} mm inside the mesh (valid: at least {MIN_CLIPPED_LENGTH_MM} mm)"
                )
            vessels[name] = _truncated(vessel, cut)
            changes.append(
                {"vessel": name, "action": "clipped", "removed_mm": round(length - cut, 2),
                 "length_mm": round(cut, 2)}
            )
    if not changes:
        return vasculature, changes
    metadata = dict(vasculature.metadata)
    metadata["clip_to_mesh"] = {"mesh": lumen.source, "margin_mm": round(margin, 3), "changes": changes}
    clipped = Vasculature(
        vasculature.name, vessels, vasculature.arch_type, vasculature.branching, metadata, vasculature.source,
        vasculature.wall_mesh,
    )
    _check_tasks(clipped, {c["vessel"]: c for c in changes}, tasks)
    return clipped, changes


def _truncated(vessel: Vessel, arc_mm: float) -> Vessel:
    """The vessel's centerline up to arc `arc_mm`, its last point interpolated there."""
    arc = vessel.arc_length_mm
    keep = arc < arc_mm - 1e-9
    end = np.array([np.interp(arc_mm, arc, vessel.points_mm[:, i]) for i in range(3)])
    points = np.concatenate([vessel.points_mm[keep], end[None]])
    radii = np.append(vessel.radii_mm[keep], np.interp(arc_mm, arc, vessel.radii_mm))
    return Vessel(vessel.name, points, radii, vessel.parent)


def _check_tasks(clipped: Vasculature, changed: dict[str, dict], tasks) -> None:
    if tasks is None:
        from envs.tasks.tasks import TASKS  # tasks build on the anatomy, not the reverse

        tasks = TASKS.values()
    for task in tasks:
        used = [v for v in (task.start_vessel, task.target_vessel) if v in changed]
        if not used or not all(v in clipped.vessels for v in (task.start_vessel, task.target_vessel)):
            continue
        try:
            task.check(clipped)
        except VasculatureError as err:
            change = changed[used[0]]
            raise VasculatureError(
                f"{clipped.source}: clip to mesh: task {task.name} no longer fits: {used[0]!r} was {change['action']} "
                f"({change.get('removed_mm', change['length_mm'])} mm) and {err}"
            ) from err


def format_clip_report(changes: list[dict], margin_mm: float) -> str:
    """One line per change, for the import's printout."""
    if not changes:
        return "clip to mesh: every centerline lies inside the mesh; nothing changed"
    lines = [f"clip to mesh (margin {margin_mm:.2f} mm = largest device radius + contact tolerance):"]
    for c in changes:
        if c["action"] == "clipped":
            lines.append(f"  {c['vessel']}: clipped {c['removed_mm']:.1f} mm, keeps {c['length_mm']:.1f} mm")
        else:
            lines.append(
                f"  {c['vessel']}: dropped ({c['outside_fraction']:.0%} of its {c['length_mm']:.1f} mm outside)"
            )
    return "\n".join(lines)
