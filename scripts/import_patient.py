"""Import a 3D Slicer / VMTK centerline export as a ThromboNav patient file.

    python scripts/import_patient.py FOLDER --out patient.json [--names map.yaml] [--mesh lumen.stl]
                                     [--root VESSEL] [--figure tree.png] [--clip-to-mesh]

FOLDER is what Slicer's Extract Centerline module leaves (a folder of `*.mrk.json` curves, or one
such file, or a `.vtp` centerline model; see `envs.anatomy.loaders`). The script

1. draws every curve in an AP view (the radiological convention of `show_patients.py`: patient
   right on the image left, cranial up, line width = lumen diameter) labelled "k: curve name"
   with its index k, to `--figure` (default: beside `--out`, `<stem>.tree.png`), so that the
   user can write the label map from the picture;
2. without `--names`, if any curve's own name is not a vessel name (`loaders.own_vessel_name`),
   lists those curves and the canonical vessels not yet named, prints a label-map template and
   stops with exit status 2, writing no patient file;
3. otherwise loads the tree (`load_vasculature(names=..., root=...)`: unnamed curves stay extra
   vessels, pieces mapped to one vessel are merged, a cycle-closing junction is named), prints
   the statistics (arch type, branching, tortuosity where defined, each vessel's length and
   radius range, and why a descriptor is missing), and writes the patient JSON atomically;
   with `--mesh`, the lumen mesh is first copied atomically next to it (`<stem>.lumen<ext>`)
   and recorded as its `wall_mesh`; with `--clip-to-mesh` as well, the centerlines are first
   clipped to the mesh (`envs.anatomy.mesh_clip`), every change printed and recorded in the
   patient's metadata.

Everything is checked before anything is written, and a failure removes what this run wrote,
so no half-written patient is left. Exit status: 0 written, 1 invalid input (the message names
the file, the element and what is valid), 2 names missing.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from envs.anatomy.loaders import Curve, load_label_map, load_vasculature, read_curves
from envs.anatomy.mesh_walls import check_wall_mesh
from envs.anatomy.vasculature import VESSEL_NAMES, Vasculature, VasculatureError, is_extra_vessel

#: A mesh check: raises VasculatureError when the mesh is not the lumen of this vasculature.
MeshCheck = Callable[[Path, Vasculature], None]


def _show_patients():
    """`scripts/show_patients.py` as a module (its projection and drawing conventions)."""
    spec = importlib.util.spec_from_file_location("show_patients", Path(__file__).with_name("show_patients.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def draw_curves(curves: list[Curve], path: Path, title: str) -> None:
    """AP drawing of every curve, labelled "k: name" (k its index in file order), written atomically."""
    show = _show_patients()
    points = np.concatenate([c.points_mm for c in curves])
    radii = np.concatenate([c.radii_mm for c in curves])
    low, high = (points - radii[:, None]).min(axis=0) - 15.0, (points + radii[:, None]).max(axis=0) + 15.0
    width_mm, height_mm = float(high[0] - low[0]), float(high[2] - low[2])
    scale_in = min(10.0 / width_mm, 14.0 / height_mm)
    figure, axes = plt.subplots(figsize=(width_mm * scale_in + 1.5, height_mm * scale_in + 1.0))
    axes.set_xlim(low[0], high[0])
    axes.set_ylim(low[2], high[2])
    axes.set_aspect("equal")
    axes.apply_aspect()
    points_per_mm = axes.get_position().width * figure.get_figwidth() * 72.0 / width_mm
    colours = plt.get_cmap("tab20")
    order = sorted(range(len(curves)), key=lambda k: -float(np.mean(curves[k].points_mm[:, 1])))
    for k in order:  # posterior first, like show_patients
        curve = curves[k]
        show._draw_polyline(axes, curve.points_mm, curve.radii_mm, colours(k % 20), points_per_mm, 1)
        middle = curve.points_mm[len(curve.points_mm) // 2]
        axes.annotate(
            f"{k}: {curve.label}",
            xy=(middle[0], middle[2]),
            fontsize=6,
            ha="center",
            va="center",
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": colours(k % 20), "alpha": 0.85},
            zorder=3,
        )
    axes.set_title(title, fontsize=9)
    axes.set_xlabel("x (mm), patient left to the right", fontsize=8)
    axes.set_ylabel("z (mm), cranial up", fontsize=8)
    axes.text(0.02, 0.01, "patient R", transform=axes.transAxes, fontsize=7, ha="left", va="bottom")
    axes.text(0.98, 0.01, "patient L", transform=axes.transAxes, fontsize=7, ha="right", va="bottom")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".png")
    os.close(fd)
    try:
        figure.savefig(tmp, dpi=130)
        os.replace(tmp, path)
    finally:
        plt.close(figure)
        if os.path.exists(tmp):
            os.unlink(tmp)


def missing_names(curves: list[Curve]) -> tuple[list[int], list[str]]:
    """Indices of curves whose own name is no vessel name, and canonical vessels no curve names."""
    unnamed = [k for k, c in enumerate(curves) if is_extra_vessel(c.name)]
    named = {c.name for c in curves}
    return unnamed, [n for n in VESSEL_NAMES if n not in named]


def format_statistics(vasculature: Vasculature) -> str:
    """The statistics of `Vasculature.statistics()` as text: descriptors, then one line per vessel."""
    stats = vasculature.statistics()
    why = stats["why_not"]

    def value(key: str, text: str | None) -> str:
        return text if stats[key] is not None else f"undefined ({why[key]})"

    ratio = stats["elevation_ratio"]
    lines = [
        f"patient {vasculature.name}: {len(vasculature.vessels)} vessels "
        f"({len(stats['extra_vessels'])} extra), {stats['total_centerline_length_mm']:.0f} mm of centerline",
        "arch type: " + value("arch_type", f"{stats['arch_type']} (elevation ratio {ratio:.2f})" if ratio else None),
        "branching: " + value("branching", stats["branching"]),
    ]
    for side in ("right", "left"):
        key = f"{side}_tortuosity"
        lines.append(f"{side} carotid tortuosity: " + value(key, f"{stats[key]:.3f}" if stats[key] else None))
    for junction in stats["cycle_junctions"]:
        lines.append(
            f"cycle: {junction['vessel']} ({junction['end']} point) meets {', '.join(junction['touches'])}; "
            "kept as wall, left out of the route graph"
        )
    curves = vasculature.metadata.get("curves", {})
    lines.append(f"{'vessel':32s}{'parent':>32s}{'length mm':>11s}{'radius mm':>14s}  curve")
    for row in stats["vessels"]:
        name = row["name"] + (" (extra)" if row["extra"] else "")
        lines.append(
            f"{name:32s}{row['parent'] or '-':>32s}{row['length_mm']:11.1f}"
            f"{row['radius_min_mm']:7.2f}-{row['radius_max_mm']:<6.2f}  {curves.get(row['name'], '')}"
        )
    return "\n".join(lines)


def _copy_atomically(source: Path, target: Path) -> None:
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    os.close(fd)
    try:
        shutil.copyfile(source, tmp)
        with open(tmp, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def import_patient(
    source: Path,
    out: Path,
    *,
    names: str | Path | None = None,
    mesh: Path | None = None,
    root: str | None = None,
    check_mesh: MeshCheck | None = None,
    clip_to_mesh: bool = False,
) -> Vasculature:
    """Load `source`, check the mesh with `check_mesh` (if both are given), then write `out`.

    The mesh is copied next to `out` as `<stem>.lumen<ext>` before the JSON is written; if
    writing the JSON fails, a mesh copy this call created is removed again.
    """
    out = Path(out)
    if out.suffix.lower() != ".json" or out.name.lower().endswith(".mrk.json"):
        raise VasculatureError(f"--out {out}: the patient file must end in .json (and not .mrk.json)")
    if clip_to_mesh and mesh is None:
        raise VasculatureError("--clip-to-mesh needs --mesh: the lumen mesh to clip the centerlines to")
    vasculature = load_vasculature(source, names=names, root=root, name=out.stem, mesh=mesh, clip_to_mesh=clip_to_mesh)
    if mesh is None:
        vasculature.save_json(out)
        return vasculature
    mesh = Path(mesh)
    if not mesh.is_file():
        raise VasculatureError(f"--mesh {mesh}: no such file")
    if check_mesh is not None:
        check_mesh(mesh, vasculature)
    out.parent.mkdir(parents=True, exist_ok=True)
    target = out.with_name(f"{out.stem}.lumen{mesh.suffix.lower()}")
    existed = target.exists()
    _copy_atomically(mesh, target)
    try:
        vasculature = dataclasses.replace(vasculature, wall_mesh=target)
        vasculature.save_json(out)
    except BaseException:
        if not existed and target.exists():
            target.unlink()
        raise
    return vasculature


def main(argv: list[str] | None = None, check_mesh: MeshCheck | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path, help="folder of .mrk.json curves, one .mrk.json, or a .vtp")
    parser.add_argument("--out", type=Path, required=True, help="patient JSON to write")
    parser.add_argument("--names", type=Path, help="label map (.yaml, .yml or .json): curve name -> vessel")
    parser.add_argument("--mesh", type=Path, help="lumen surface mesh, copied next to --out as its wall")
    parser.add_argument("--root", help="root vessel when there is no right_common_femoral")
    parser.add_argument(
        "--clip-to-mesh",
        action="store_true",
        help="cut distal centerlines that run past the mesh a safe margin inside it, drop mostly-outside "
        "extra vessels, print and record each change (envs.anatomy.mesh_clip)",
    )
    parser.add_argument("--figure", type=Path, help="tree drawing (default: <out stem>.tree.png beside --out)")
    args = parser.parse_args(argv)
    check_mesh = check_mesh or check_wall_mesh
    figure = args.figure or args.out.with_name(f"{args.out.stem}.tree.png")
    try:
        curves, _ = read_curves(args.source)
        draw_curves(curves, figure, f"{args.source.name}: {len(curves)} curves, AP view (k: curve name)")
        print(f"drew {len(curves)} curves to {figure}")
        if args.names is None:
            unnamed, absent = missing_names(curves)
            if unnamed:
                print(
                    f"{len(unnamed)} curves have no vessel name: "
                    + ", ".join(f"{k}: {curves[k].label!r}" for k in unnamed)
                )
                print("vessels not named by any curve: " + (", ".join(absent) or "none"))
                print(
                    "write a label map from the drawing and pass it with --names; unlisted curves stay extra vessels:"
                )
                for k in unnamed:
                    print(f'  "{curves[k].label}": <vessel>    # curve {k}')
                return 2
        else:
            load_label_map(args.names)  # report a bad map before the tree is inferred
        vasculature = import_patient(
            args.source,
            args.out,
            names=args.names,
            mesh=args.mesh,
            root=args.root,
            check_mesh=check_mesh,
            clip_to_mesh=args.clip_to_mesh,
        )
    except VasculatureError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(format_statistics(vasculature))
    print(f"wrote {args.out}" + (f" and {vasculature.wall_mesh}" if vasculature.wall_mesh else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
