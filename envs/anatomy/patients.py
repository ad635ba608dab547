"""The ten shipped patient vasculatures P01-P10, a fixed and versioned stand-in for the paper's CTAs.

Robertshaw et al. ("World Model for AI Autonomous Navigation in Mechanical Thrombectomy",
MICCAI 2025) trained and tested on ten
CTA-derived vasculatures: 8 type I and 2 type II aortic arches, mean right and left carotid
tortuosity 1.19 +/- 0.07 and 1.14 +/- 0.05, all sharing one scaled abdominal-thoracic section.
Their CTAs are not public, so `PATIENT_SPECS` fixes one generator seed and one parameter set per
patient (`envs.anatomy.generator`) chosen to match those statistics:

* arch types I x 8 and II x 2 (as measured by `Vasculature.elevation_ratio`);
* two bovine arches (P03 type I, P08 type II; the bovine variant is 15.5 % in 2,037 CTAs);
* per-patient tortuosity targets whose sample mean and SD are 1.19 / 0.070 (right) and
  1.14 / 0.050 (left), correlated between sides (r = 0.65); seeds are 100 + patient number.

The ten measure 678-919 mm (mean 830) of centerline from the femoral access to the end of the
right ICA (a typical adult route is about 0.8 m), and 260-336 mm from the descending aorta 80 mm
below the isthmus to the carotid bifurcations (stEVE's arches: 250-340 mm to their branch ends).

The geometry is shipped as JSON in `envs/anatomy/data/` (the `Vasculature.save_json` format,
0.01 mm resolution, generator version, seed and parameters in `metadata`) so that a patient
never changes under a user's feet. `python scripts/generate_patients.py` rewrites the files;
with `--check` it verifies that they equal what the generator makes now.
"""

from __future__ import annotations

import importlib.resources
import json
from dataclasses import dataclass
from pathlib import Path

from envs.anatomy.generator import GeneratorParameters, generate_vasculature
from envs.anatomy.vasculature import Vasculature

#: Shipped files may differ from a fresh generation by one rounding step (0.01 mm) at most:
#: a last-bit difference in a platform's maths library can flip a rounding, nothing more.
SHIPPED_TOLERANCE = 0.0101


@dataclass(frozen=True)
class PatientSpec:
    """How one shipped patient is generated."""

    patient_id: str
    seed: int
    params: GeneratorParameters


def _spec(number: int, arch_type: str, branching: str, right: float, left: float) -> PatientSpec:
    patient_id = f"P{number:02d}"
    params = GeneratorParameters(
        arch_type=arch_type, branching=branching, right_tortuosity=right, left_tortuosity=left
    )
    return PatientSpec(patient_id, 100 + number, params)


PATIENT_SPECS: dict[str, PatientSpec] = {
    spec.patient_id: spec
    for spec in (
        _spec(1, "I", "normal", 1.301, 1.151),
        _spec(2, "I", "normal", 1.119, 1.086),
        _spec(3, "I", "bovine", 1.210, 1.205),
        _spec(4, "II", "normal", 1.160, 1.129),
        _spec(5, "I", "normal", 1.251, 1.118),
        _spec(6, "I", "normal", 1.079, 1.097),
        _spec(7, "I", "normal", 1.190, 1.172),
        _spec(8, "II", "bovine", 1.271, 1.227),
        _spec(9, "I", "normal", 1.139, 1.075),
        _spec(10, "I", "normal", 1.180, 1.140),
    )
}


def list_patients() -> list[str]:
    """The shipped patient ids, in order: ["P01", ..., "P10"]."""
    return list(PATIENT_SPECS)


def _check_id(patient_id: object) -> str:
    if not isinstance(patient_id, str) or patient_id not in PATIENT_SPECS:
        raise ValueError(f"unknown patient id {patient_id!r}; valid ids are {', '.join(PATIENT_SPECS)}")
    return str(patient_id)


def patient_file(patient_id: str) -> Path:
    """Where the patient's JSON lives inside the installed package (it may not exist yet)."""
    patient_id = _check_id(patient_id)
    return Path(str(importlib.resources.files("envs.anatomy").joinpath("data", f"{patient_id}.json")))


def load_patient(patient_id: str) -> Vasculature:
    """The shipped vasculature of `patient_id` ("P01" ... "P10"), read from package data."""
    path = patient_file(patient_id)
    if not path.is_file():
        raise FileNotFoundError(
            f"patient file for {patient_id} is missing ({path.name} in envs/anatomy/data); "
            "regenerate it with `python scripts/generate_patients.py`"
        )
    return Vasculature.load_json(path)


def patient_path(spec: str) -> Path | None:
    """The patient file a patient spec names: None for a shipped id, else the JSON file itself or
    the one patient JSON inside a folder (what `scripts/import_patient.py --out` writes).

    Raises ValueError naming the spec and what is valid when it is neither.
    """
    if isinstance(spec, str) and spec in PATIENT_SPECS:
        return None
    valid = f"valid are the shipped ids {', '.join(PATIENT_SPECS)} or a patient file (.json) or a folder holding one"
    if not isinstance(spec, str | Path) or not str(spec).strip():
        raise ValueError(f"patient {spec!r} is invalid; {valid}")
    path = Path(spec).expanduser()
    if path.is_dir():
        files = sorted(p for p in path.glob("*.json") if not p.name.lower().endswith(".mrk.json"))
        if len(files) != 1:
            found = ", ".join(p.name for p in files) or "none"
            raise ValueError(f"patient folder {str(spec)!r} must hold exactly one patient .json file (found: {found})")
        return files[0].resolve()
    if path.is_file() and path.suffix.lower() == ".json":
        return path.resolve()
    raise ValueError(f"unknown patient {str(spec)!r}: not a shipped id, and no such .json file or folder; {valid}")


def load_patient_spec(spec: str) -> Vasculature:
    """The vasculature of a shipped id or of a patient file or folder (`patient_path`)."""
    path = patient_path(spec)
    return load_patient(spec) if path is None else Vasculature.load_json(path)


def patient_label(spec: str) -> str:
    """A short name for tables: the id of a shipped patient, else the patient file's name without .json
    (of a spec as `EnvConfig.patients` stores it: an id or a resolved file; the file need not exist)."""
    return spec if spec in PATIENT_SPECS else Path(spec).stem


def generate_patient(patient_id: str) -> Vasculature:
    """Make `patient_id` afresh with the generator (what the shipped file should contain)."""
    spec = PATIENT_SPECS[_check_id(patient_id)]
    vasculature = generate_vasculature(spec.seed, spec.params, name=spec.patient_id)
    vasculature.metadata["patient_id"] = spec.patient_id
    return vasculature


def shipped_differences(patient_id: str, path: Path | None = None, limit: int = 10) -> list[str]:
    """How the shipped file (or `path`) differs from a fresh generation (empty if they agree).

    Everything is compared exactly except numbers, which may differ by `SHIPPED_TOLERANCE`.
    Reports at most `limit` differences, each naming the JSON path of the element.
    """
    path = patient_file(patient_id) if path is None else Path(path)
    if not path.is_file():
        return [f"{path.name}: file is missing"]
    shipped = json.loads(path.read_text())
    fresh = json.loads(json.dumps(generate_patient(patient_id).to_dict()))
    differences: list[str] = []
    _compare(shipped, fresh, path.name, differences, limit)
    return differences


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _compare(shipped: object, fresh: object, where: str, out: list[str], limit: int) -> None:
    if len(out) >= limit:
        return
    if _is_number(shipped) and _is_number(fresh):
        if abs(float(shipped) - float(fresh)) > SHIPPED_TOLERANCE:
            out.append(f"{where}: shipped {shipped}, generated {fresh}")
    elif type(shipped) is not type(fresh):
        out.append(f"{where}: shipped {shipped!r:.60}, generated {fresh!r:.60}")
    elif isinstance(shipped, dict):
        if set(shipped) != set(fresh):
            out.append(
                f"{where}: keys differ, shipped only {sorted(set(shipped) - set(fresh))}, "
                f"generated only {sorted(set(fresh) - set(shipped))}"
            )
            return
        for key in shipped:
            _compare(shipped[key], fresh[key], f"{where}.{key}", out, limit)
    elif isinstance(shipped, list):
        if len(shipped) != len(fresh):
            out.append(f"{where}: {len(shipped)} entries shipped, {len(fresh)} generated")
            return
        for i, (a, b) in enumerate(zip(shipped, fresh, strict=True)):
            _compare(a, b, f"{where}[{i}]", out, limit)
    elif shipped != fresh:
        out.append(f"{where}: shipped {shipped!r:.60}, generated {fresh!r:.60}")
