"""Print the clinical descriptors of the ten shipped patients, as the paper reports them.

    python scripts/describe_patients.py          # a table, then a mean +/- SD line
    python scripts/describe_patients.py --json   # a JSON list, one object per patient

Per patient: declared arch type and the measured elevation ratio (height of the BCT origin
below the arch top in LCCA diameters) with the type it implies, branching pattern, right and
left carotid tortuosity (CCA origin -> ICA end, distance metric), vessel count and total
centerline length (mm). Success looks like 8 type I and 2 type II arches and tortuosity means
of 1.19 (right) and 1.14 (left).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from envs.anatomy.patients import list_patients, load_patient


def describe(patient_id: str) -> dict:
    """The row of one patient, from `Vasculature.statistics()` (shared with import_patient.py)."""
    vasculature = load_patient(patient_id)
    stats = vasculature.statistics()
    return {
        "patient_id": patient_id,
        "arch_type": stats["declared_arch_type"],
        "elevation_ratio": round(stats["elevation_ratio"], 3),
        "measured_arch_type": stats["arch_type"],
        "branching": stats["declared_branching"],
        "measured_branching": stats["branching"],
        "right_tortuosity": round(stats["right_tortuosity"], 4),
        "left_tortuosity": round(stats["left_tortuosity"], 4),
        "vessel_count": len(vasculature.vessels),
        "total_centerline_length_mm": round(stats["total_centerline_length_mm"], 1),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print a JSON list instead of a table")
    args = parser.parse_args(argv)
    rows = [describe(patient_id) for patient_id in list_patients()]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(
        f"{'patient':8s}{'arch':>6s}{'ratio':>8s}{'meas.':>7s}  {'branching':10s}{'tort R':>8s}{'tort L':>8s}"
        f"{'vessels':>9s}{'length mm':>11s}"
    )
    for row in rows:
        print(
            f"{row['patient_id']:8s}{row['arch_type']:>6s}{row['elevation_ratio']:8.2f}"
            f"{row['measured_arch_type']:>7s}  {row['branching']:10s}{row['right_tortuosity']:8.3f}"
            f"{row['left_tortuosity']:8.3f}{row['vessel_count']:9d}{row['total_centerline_length_mm']:11.0f}"
        )
    right = np.array([row["right_tortuosity"] for row in rows])
    left = np.array([row["left_tortuosity"] for row in rows])
    types = [row["measured_arch_type"] for row in rows]
    print(
        f"tortuosity mean +/- sd: right {right.mean():.3f} +/- {right.std(ddof=1):.3f}, "
        f"left {left.mean():.3f} +/- {left.std(ddof=1):.3f} (paper: 1.19 +/- 0.07, 1.14 +/- 0.05)"
    )
    print(
        "arch types: "
        + ", ".join(f"{t} x {types.count(t)}" for t in ("I", "II", "III") if t in types)
        + f"; bovine x {sum(row['branching'] == 'bovine' for row in rows)}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
