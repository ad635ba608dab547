"""Seeded parametric generator of femoral-to-carotid vasculatures, grounded in published anatomy.

The paper (Robertshaw et al., MICCAI 2025, section "In silico environment") built each
of its ten patients by joining ONE abdominal-thoracic CTA centerline set (femorals, iliacs,
abdominal and descending thoracic aorta), scaled so that the radius of its last descending-aorta
point matched the first point of the patient's aortic arch, to that patient's arch-and-neck CTA
centerlines. We cannot ship CTA data, so this module rebuilds the same construction from
published statistics:

* `build_shared_lower_body` makes the lower-body section once, from a fixed seed.
* `build_upper_body` makes one patient's aortic arch, ascending aorta, supra-aortic branches and
  neck vessels from that patient's seed and parameters.
* `join_lower_body` scales the shared section by (arch start radius / its last radius), as the
  paper does, and joins it to the arch.
* `generate_vasculature` does all three and returns a validated `Vasculature`.

Construction. Centerlines are C2 cubic splines through anatomical landmarks (with seeded
jitter), resampled every 1 mm (1.5 mm along the abdominal/thoracic and ascending aorta). Each
branch starts exactly on a parent centerline point and leaves it along a short straight lead, so
its take-off direction and the point where it crosses the parent's wall are exact. The arch is
two quarter-ellipses in an oblique plane, taller on the ascending side for elevated types; the
BCT is then placed along it so that `Vasculature.elevation_ratio` meets the target. Carotid
tortuosity comes from two smooth undulation modes along the CCA -> ICA route whose common
amplitude is solved by bisection to meet the requested `Vasculature.tortuosity`. If lumens of two
vessels then touch away from their junctions (`find_lumen_overlaps`), the patient is redrawn
from `default_rng((seed, attempt))`; the attempt is recorded in the metadata.

Published figures used (the full table with its sources is `DIAMETER_STATS_MM` below):

* Lumen diameters: common femoral 7.3 mm, external / common iliac 7.5 / 9 mm (CTA survey;
  Sandgren et al. 1999, "The diameter of the common femoral artery in healthy human: influence of
  sex, age, and body size", J Vasc Surg 29(3)); infrarenal aorta 17 (F) / 19 (M) mm (Zhu et al.
  2021, Sci Rep); thoracic aorta by helical CT, sinus 29.8 +/- 4.6, ascending 30.9 +/- 4.1,
  proximal arch 27.7 +/- 3.7, distal arch 26.1 +/- 4.1, isthmus 24.7 +/- 4.0, diaphragm
  24.3 +/- 3.5 mm (Hager et al. 2002, "Diameters of the thoracic aorta throughout life as measured
  with helical computed tomography", J Thorac Cardiovasc Surg 123(6)); great-vessel origins BCT
  12.5 +/- 2.0, LCCA 8.3 +/- 1.5, LSA 10.4 +/- 2.2 mm (arch CTA series, n = 217); BCT length
  38.2 +/- 9.5 mm (cadaver series); common carotid 6.1 +/- 0.8 (F) / 6.5 +/- 1.0 (M), ICA
  4.7 +/- 0.8 (F) / 5.1 +/- 0.9 (M) mm (Krejza et al. 2006, "Carotid artery diameter in men and
  women and the relation to body and neck size", Stroke 37(4)); carotid bulb 7.6 +/- 1.0 and
  distal cervical ICA 4.7 +/- 0.5 mm (Baz et al. 2021, "Morphometry of the entire internal carotid
  artery on CT angiography", Medicina 57(8) 832); ECA 4.1-4.3 mm (CTA series); vertebral
  3.5-3.9 mm (Rai et al. 2012, JNIS). Sex-specific values are pooled; where a range and no SD is
  published, the SD is our estimate (marked "sd assumed" in `DIAMETER_STATS_MM`).
* Carotid bifurcation (ICA-ECA) angle 36 +/- 10 degrees (age <= 40), bifurcation at C3-C4.
* Arch elevation types (Madhwal et al. 2008, "Predictors of difficult carotid stenting as
  determined by aortic arch angiography", J Invasive Cardiol; the clinical classification
  the paper uses): the height of the BCT origin below the top of the arch in LCCA diameters,
  I < 1, II 1-2, III > 2, as measured by `Vasculature.elevation_ratio`.
* Branching patterns: normal, and the "bovine" common origin of the BCT and LCCA (3-26 %).
* Carotid tortuosity by the distance metric (Bullitt et al. 2003, "Measuring tortuosity of the
  intracerebral vasculature from MRA images", IEEE TMI 22(9)), measured by
  `Vasculature.tortuosity` from the CCA origin to the end of the ICA. Our ICA is the cervical
  ICA, ending at the skull base (the guide-catheter target of the first phase of thrombectomy).

Frame: millimetres, +z cranial, +x patient-left, -y anterior. The origin has y = z = 0 at the
aortic bifurcation (about the umbilicus, L4); x = 0 is the mid-sagittal plane of the chest and
neck. Vessel directions follow `envs.anatomy.vasculature` (the root is the right common femoral
artery; every branch runs away from the access).

Determinism: every random number comes from `numpy.random.default_rng(seed)`, drawn in a fixed
order, so the same seed and parameters give the identical vasculature.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

from envs.anatomy.vasculature import (
    ARCH_TYPES,
    BRANCHING_PATTERNS,
    VESSEL_NAMES,
    Vasculature,
    Vessel,
    angle_between_deg,
)

#: Bumped whenever the same seed and parameters would give different geometry.
GENERATOR_VERSION = 1
GENERATOR_NAME = "envs.anatomy.generator"
#: The one seed of the shared femoral-abdominal-thoracic section (as the paper's single CTA).
LOWER_BODY_SEED = 20250

#: Requested carotid tortuosity (CCA origin -> ICA end, Bullitt distance metric) must lie here.
#: The undeformed route of a seed measures 1.01-1.06 (longest for bovine and elevated arches), and
#: a request below it is refused naming both; above 1.45 the undulations crowd the neck vessels.
TORTUOSITY_RANGE = (1.02, 1.45)
#: Elevation ratios accepted per arch type (the clinical bands with a 0.05 margin at the edges).
ELEVATION_RATIO_RANGES: dict[str, tuple[float, float]] = {
    "I": (0.1, 0.95),
    "II": (1.05, 1.95),
    "III": (2.05, 3.2),
}
#: When no ratio is requested, one is drawn uniformly from the middle of the type's band.
ELEVATION_RATIO_DRAW: dict[str, tuple[float, float]] = {"I": (0.3, 0.85), "II": (1.2, 1.8), "III": (2.3, 2.9)}

#: Centerline point spacing (mm): aorta, then all other vessels (arch finer, for BCT placement).
AORTA_SPACING_MM = 1.5
BRANCH_SPACING_MM = 1.0
#: Every coordinate and radius in the output is rounded to this many decimals (0.01 mm).
ROUND_DECIMALS = 2
#: Direction of a branch = chord from its first point to the point this far along it.
BRANCH_DIRECTION_SPAN_MM = 10.0
#: Draws are clipped at this many standard deviations from the published mean.
CLIP_SD = 2.0
#: Lumens may touch only within this distance (plus both radii) of a junction; elsewhere they must
#: keep `MIN_LUMEN_GAP_MM` apart, or the generator redraws (up to `MAX_ATTEMPTS` times).
JUNCTION_ZONE_MM = 12.0
MIN_LUMEN_GAP_MM = 0.5
MAX_ATTEMPTS = 8
#: Correlation of one diameter with its group's shared size factor (aorta, carotids, ...).
SIZE_CORRELATION = 0.8


@dataclass(frozen=True)
class DiameterStat:
    """A published lumen diameter: mean and SD in mm, and where it comes from."""

    mean_mm: float
    sd_mm: float
    group: str
    source: str
    clip_sd: float = CLIP_SD


DIAMETER_STATS_MM: dict[str, DiameterStat] = {
    # Lower body: the shared section is a reference adult at these means (see `_lower_body_cached`).
    "common_femoral": DiameterStat(7.3, 0.8, "lower", "CTA survey; Sandgren 1999 (sd assumed)"),
    "external_iliac": DiameterStat(7.5, 0.8, "lower", "CTA survey (sd assumed)"),
    "common_iliac": DiameterStat(9.0, 1.0, "lower", "CTA survey (sd assumed)"),
    "infrarenal_aorta": DiameterStat(18.0, 2.0, "lower", "Zhu 2021, median 17 F / 19 M (sd assumed)"),
    "aorta_at_diaphragm": DiameterStat(24.3, 3.5, "lower", "Hager 2002"),
    "lower_body_isthmus": DiameterStat(24.7, 4.0, "lower", "Hager 2002"),
    # Thoracic aorta of each patient.
    # The isthmus also sets the scale of the shared lower body (as in the paper), hence the body
    # length: clipped at 1.5 SD to keep femoral-to-ICA paths near the typical adult 0.8 m.
    "aortic_isthmus": DiameterStat(24.7, 4.0, "aorta", "Hager 2002", clip_sd=1.5),
    "distal_arch": DiameterStat(26.1, 4.1, "aorta", "Hager 2002"),
    "proximal_arch": DiameterStat(27.7, 3.7, "aorta", "Hager 2002"),
    "ascending_aorta": DiameterStat(30.9, 4.1, "aorta", "Hager 2002"),
    "aortic_sinus": DiameterStat(29.8, 4.6, "aorta", "Hager 2002"),
    # Great-vessel origins.
    "brachiocephalic_origin": DiameterStat(12.5, 2.0, "great_vessels", "arch CTA series, n=217"),
    "left_common_carotid_origin": DiameterStat(8.3, 1.5, "great_vessels", "arch CTA series, n=217"),
    "left_subclavian_origin": DiameterStat(10.4, 2.2, "great_vessels", "arch CTA series, n=217"),
    "right_subclavian_origin": DiameterStat(10.4, 2.2, "great_vessels", "subclavian origin ~10 mm, as LSA"),
    # Neck, per side.
    "common_carotid": DiameterStat(6.3, 0.9, "carotid", "Krejza 2006, pooled 6.1 F / 6.5 M"),
    "carotid_bulb": DiameterStat(7.6, 1.0, "carotid", "Baz 2021"),
    "internal_carotid": DiameterStat(4.9, 0.85, "carotid", "Krejza 2006, pooled 4.7 F / 5.1 M"),
    "distal_cervical_ica": DiameterStat(4.7, 0.5, "carotid", "Baz 2021"),
    "external_carotid": DiameterStat(4.2, 0.4, "carotid", "CTA series 4.1-4.3 (sd assumed)"),
    "vertebral": DiameterStat(3.7, 0.4, "vertebral", "Rai 2012, 3.5-3.9 (sd assumed)"),
}

#: Ascending-side height over half-width of the arch, per elevation type (taller = more elevated).
ARCH_ASCENDING_ASPECT = {"I": 0.95, "II": 1.15, "III": 1.35}
#: ICA-ECA angle between the first 10 mm of each branch: mean, SD, clip (degrees).
ICA_ECA_ANGLE_DEG = (36.0, 10.0, 20.0, 56.0)
#: BCT length from its exit through the arch wall to its bifurcation: mean, SD, clip (mm).
BCT_LENGTH_MM = (38.2, 9.5, 25.0, 55.0)

_Z = np.array([0.0, 0.0, 1.0])


# ============================================================================ parameters
@dataclass(frozen=True)
class GeneratorParameters:
    """What a caller chooses about a patient; everything else is drawn from the seed.

    `elevation_ratio` None draws a ratio in the middle of the arch type's band
    (`ELEVATION_RATIO_DRAW`); a number fixes it (it must lie in `ELEVATION_RATIO_RANGES`).
    Tortuosities are the targets for `Vasculature.tortuosity(side)`; the generator solves the
    amplitude of the carotid undulations to meet them.
    """

    arch_type: str = "I"
    branching: str = "normal"
    right_tortuosity: float = 1.19
    left_tortuosity: float = 1.14
    elevation_ratio: float | None = None
    include_vertebrals: bool = True

    def __post_init__(self) -> None:
        if self.arch_type not in ARCH_TYPES:
            raise ValueError(f"arch_type {self.arch_type!r} is not valid; choose one of {ARCH_TYPES}")
        if self.branching not in BRANCHING_PATTERNS:
            raise ValueError(f"branching {self.branching!r} is not valid; choose one of {BRANCHING_PATTERNS}")
        low, high = TORTUOSITY_RANGE
        for side in ("right", "left"):
            value = getattr(self, f"{side}_tortuosity")
            if isinstance(value, bool) or not isinstance(value, int | float) or not low <= value <= high:
                raise ValueError(
                    f"{side}_tortuosity {value!r} is out of range; it must be in [{low}, {high}]"
                )
        if self.elevation_ratio is not None:
            low, high = ELEVATION_RATIO_RANGES[self.arch_type]
            value = self.elevation_ratio
            if isinstance(value, bool) or not isinstance(value, int | float) or not low <= value <= high:
                raise ValueError(
                    f"elevation_ratio {value!r} does not fit arch type {self.arch_type}; "
                    f"it must be in [{low}, {high}] (or None to draw one)"
                )
        if not isinstance(self.include_vertebrals, bool):
            raise ValueError(f"include_vertebrals must be True or False, got {self.include_vertebrals!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping) -> GeneratorParameters:
        """Parameters from `to_dict` output (as stored in a patient file's metadata)."""
        unknown = sorted(set(data) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(
                f"unknown generator parameter(s) {unknown}; valid: {sorted(cls.__dataclass_fields__)}"
            )
        return cls(**data)


def _validate_seed(seed: object) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed {seed!r} is not valid; it must be a non-negative integer")
    return int(seed)


# ============================================================================ curve helpers
def _unit(vector: np.ndarray) -> np.ndarray:
    vector = np.asarray(vector, dtype=np.float64)
    return vector / np.linalg.norm(vector)


def _arc(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def _spline(
    control_mm: np.ndarray,
    start_tangent: np.ndarray | None = None,
    end_tangent: np.ndarray | None = None,
    step_mm: float = 0.1,
) -> tuple[np.ndarray, list[int]]:
    """A C2 cubic through the control points, densely sampled; also the sample index of each knot.

    Chord-length parametrisation; clamped to the given unit tangents at the ends, natural where
    none is given.
    """
    control = np.asarray(control_mm, dtype=np.float64)
    knots = _arc(control)
    bc_start = (1, _unit(start_tangent)) if start_tangent is not None else (2, np.zeros(3))
    bc_end = (1, _unit(end_tangent)) if end_tangent is not None else (2, np.zeros(3))
    curve = CubicSpline(knots, control, bc_type=(bc_start, bc_end))
    params, knot_index = [np.array([0.0])], [0]
    for t0, t1 in zip(knots[:-1], knots[1:], strict=True):
        count = max(2, int(math.ceil((t1 - t0) / step_mm)))
        params.append(np.linspace(t0, t1, count + 1)[1:])
        knot_index.append(knot_index[-1] + count)
    dense = curve(np.concatenate(params))
    dense[0], dense[-1] = control[0], control[-1]
    for i, k in enumerate(knot_index):
        dense[k] = control[i]
    return dense, knot_index


def _lead_then_spline(
    origin_mm: np.ndarray,
    direction: np.ndarray,
    lead_mm: float,
    control_mm: list,
    end_tangent: np.ndarray | None = None,
) -> tuple[np.ndarray, list[int]]:
    """A straight lead of `lead_mm` from `origin_mm`, then a tangent-continuous spline.

    The lead makes where a branch leaves its parent's lumen, and its initial direction, exact.
    Returns the dense curve and the dense index of each control point (lead end first).
    """
    direction = _unit(direction)
    count = max(2, int(math.ceil(lead_mm / 0.1)))
    lead = origin_mm + np.linspace(0.0, lead_mm, count + 1)[:, None] * direction
    tail, knot_index = _spline(np.vstack([lead[-1], *control_mm]), direction, end_tangent)
    return np.vstack([lead, tail[1:]]), [count + k for k in knot_index]


def _resample(dense_mm: np.ndarray, spacing_mm: float) -> np.ndarray:
    """Points at equal arc-length steps of about `spacing_mm`, keeping both end points."""
    arc = _arc(dense_mm)
    segments = max(1, int(round(arc[-1] / spacing_mm)))
    targets = np.linspace(0.0, arc[-1], segments + 1)
    out = np.column_stack([np.interp(targets, arc, dense_mm[:, k]) for k in range(3)])
    out[0], out[-1] = dense_mm[0], dense_mm[-1]
    return out


def _profile(arc_mm: np.ndarray, knots_mm: list[float], radii_mm: list[float]) -> np.ndarray:
    """Piecewise-linear radius along the arc (knots beyond the vessel are clamped)."""
    return np.interp(arc_mm, np.asarray(knots_mm, dtype=np.float64), np.asarray(radii_mm, dtype=np.float64))


def _vessel(
    name: str,
    parent: str | None,
    dense_mm: np.ndarray,
    spacing_mm: float,
    radius_of_arc: Callable[[np.ndarray, float], np.ndarray],
    first_point: np.ndarray | None = None,
) -> Vessel:
    """Resample a dense curve into a `Vessel`; `first_point` pins the start exactly on the parent."""
    points = _resample(dense_mm, spacing_mm)
    if first_point is not None:
        points[0] = first_point
    arc = _arc(points)
    return Vessel(name, points, radius_of_arc(arc, float(arc[-1])), parent)


def _index_at_arc(vessel: Vessel, arc_mm: float) -> int:
    """Index of the vessel's point nearest to arc length `arc_mm` (clamped inside the vessel)."""
    arc = vessel.arc_length_mm
    return int(np.clip(np.argmin(np.abs(arc - arc_mm)), 1, len(arc) - 2))


def initial_direction(vessel: Vessel, span_mm: float = BRANCH_DIRECTION_SPAN_MM) -> np.ndarray:
    """Unit chord from a vessel's first point to the point `span_mm` along it: its take-off direction."""
    point, _ = vessel.point_at(span_mm)
    return _unit(point - vessel.points_mm[0])


def branch_angle_deg(
    vasculature: Vasculature, first: str, second: str, span_mm: float = BRANCH_DIRECTION_SPAN_MM
) -> float:
    """Angle (degrees) between the take-off directions of two vessels, e.g. ICA and ECA."""
    return angle_between_deg(
        initial_direction(vasculature.vessels[first], span_mm),
        initial_direction(vasculature.vessels[second], span_mm),
    )


# ============================================================================ random draws
class _Draw:
    """The patient's random numbers, drawn in a fixed order and recorded for the metadata."""

    def __init__(self, seed: int | tuple[int, int]) -> None:
        self.rng = np.random.default_rng(seed)
        self.record: dict[str, float] = {}
        self._group_z: dict[str, float] = {}

    def normal(self, key: str, mean: float, sd: float, low: float, high: float) -> float:
        value = float(np.clip(self.rng.normal(mean, sd), low, high))
        self.record[key] = value
        return value

    def uniform(self, key: str, low: float, high: float) -> float:
        value = float(self.rng.uniform(low, high))
        self.record[key] = value
        return value

    def jitter(self, sd_mm: float) -> np.ndarray:
        return self.rng.normal(0.0, sd_mm, 3)

    def diameter(self, key: str, stat_name: str) -> float:
        """A diameter (mm) correlated with the other diameters of its group, clipped to +/- clip_sd."""
        stat = DIAMETER_STATS_MM[stat_name]
        if stat.group not in self._group_z:
            self._group_z[stat.group] = float(self.rng.standard_normal())
        own = float(self.rng.standard_normal())
        z = SIZE_CORRELATION * self._group_z[stat.group] + math.sqrt(1.0 - SIZE_CORRELATION**2) * own
        value = stat.mean_mm + stat.sd_mm * float(np.clip(z, -stat.clip_sd, stat.clip_sd))
        self.record[f"diameter_{key}_mm"] = value
        return value


# ============================================================================ shared lower body
@functools.lru_cache(maxsize=4)
def _lower_body_cached(seed: int) -> tuple[Vessel, ...]:
    draw = _Draw(seed)
    # A reference adult: the published mean diameters; the seed shapes the centerlines only.
    # Each patient's size comes in through the scale of `join_lower_body`, as in the paper.
    r_cfa, r_eia, r_cia, r_infrarenal, r_diaphragm, r_isthmus = (
        DIAMETER_STATS_MM[name].mean_mm / 2.0
        for name in (
            "common_femoral",
            "external_iliac",
            "common_iliac",
            "infrarenal_aorta",
            "aorta_at_diaphragm",
            "lower_body_isthmus",
        )
    )
    aortic_bifurcation = np.array([3.0, 0.0, 0.0])
    vessels: list[Vessel] = []
    for side, sign in (("right", -1.0), ("left", 1.0)):
        # Access (femoral head) -> inguinal ligament -> along the pelvic brim -> sacro-iliac joint
        # (iliac bifurcation) -> aortic bifurcation at L4, as one smooth curve cut at its knots.
        iliac_bifurcation = np.array([32.0 * sign, 9.0, -38.0]) + draw.jitter(2.0)
        inguinal_ligament = np.array([63.0 * sign, -22.0, -115.0]) + draw.jitter(2.0)
        access = np.array([65.0 * sign, -29.0, -144.0]) + draw.jitter(1.5)
        mid_external = 0.5 * (iliac_bifurcation + inguinal_ligament) + np.array([6.0 * sign, -4.0, 0.0])
        mid_common = 0.5 * (aortic_bifurcation + iliac_bifurcation) + draw.jitter(1.5)
        chain = np.array(
            [access, inguinal_ligament, mid_external, iliac_bifurcation, mid_common, aortic_bifurcation]
        )
        dense, knots = _spline(chain)
        pieces = {  # vessel: (dense piece from the access upward, radius at its lower and upper end)
            "common_femoral": (dense[: knots[1] + 1], 0.97 * r_cfa, r_cfa),
            "external_iliac": (dense[knots[1] : knots[3] + 1], r_cfa, r_eia),
            "common_iliac": (dense[knots[3] :], 1.1 * r_eia, 1.05 * r_cia),
        }
        chain_vessels = {
            kind: _vessel(kind, None, piece, BRANCH_SPACING_MM, _linear_taper(r_low, r_high))
            for kind, (piece, r_low, r_high) in pieces.items()
        }
        if side == "right":  # the access side: runs toward the aorta, the femoral is the root
            parents = {
                "common_femoral": None,
                "external_iliac": "common_femoral",
                "common_iliac": "external_iliac",
            }
            order = ("common_femoral", "external_iliac", "common_iliac")
        else:  # the far side runs away from the aortic bifurcation
            parents = {
                "common_iliac": None,
                "external_iliac": "common_iliac",
                "common_femoral": "external_iliac",
            }
            order = ("common_iliac", "external_iliac", "common_femoral")
        for kind in order:
            vessel = chain_vessels[kind]
            points, radii = (
                (vessel.points_mm, vessel.radii_mm)
                if side == "right"
                else (
                    vessel.points_mm[::-1].copy(),
                    vessel.radii_mm[::-1].copy(),
                )
            )
            parent = f"{side}_{parents[kind]}" if parents[kind] else None
            if side == "left" and kind == "common_iliac":
                parent = "abdominal_aorta"
            vessels.append(Vessel(f"{side}_{kind}", points, radii, parent))

    hiatus = np.array([1.0, 25.0, 122.0]) + draw.jitter(2.0)
    aorta_control = [  # aortic bifurcation (L4) -> aortic hiatus (T12) -> isthmus (T4), left of the spine
        aortic_bifurcation,
        np.array([2.0, 8.0, 40.0]) + draw.jitter(2.0),
        np.array([1.0, 16.0, 82.0]) + draw.jitter(2.0),
        hiatus,
        np.array([6.0, 34.0, 180.0]) + draw.jitter(2.0),
        np.array([13.0, 39.0, 240.0]) + draw.jitter(2.0),
        np.array([19.0, 35.0, 300.0]) + draw.jitter(2.0),
    ]
    aorta_dense, aorta_knots = _spline(np.array(aorta_control), end_tangent=_Z)
    cut = aorta_knots[3]
    r_suprarenal = 0.5 * (r_infrarenal + r_diaphragm)
    abdominal = _vessel(
        "abdominal_aorta",
        "right_common_iliac",
        aorta_dense[: cut + 1],
        AORTA_SPACING_MM,
        lambda arc, total: _profile(
            arc,
            [0.0, 0.25 * total, 0.65 * total, total],
            [0.9 * r_infrarenal, r_infrarenal, r_suprarenal, r_diaphragm],
        ),
    )
    thoracic = _vessel(
        "descending_thoracic_aorta",
        "abdominal_aorta",
        aorta_dense[cut:],
        AORTA_SPACING_MM,
        _linear_taper(r_diaphragm, r_isthmus),
    )
    return (*vessels, abdominal, thoracic)


def _linear_taper(r_start_mm: float, r_end_mm: float) -> Callable[[np.ndarray, float], np.ndarray]:
    """Radius varying linearly from the first to the last point of a vessel."""
    return lambda arc, total: _profile(arc, [0.0, total], [r_start_mm, r_end_mm])


def build_shared_lower_body(seed: int = LOWER_BODY_SEED) -> dict[str, Vessel]:
    """The femoral-iliac-abdominal-thoracic section shared by all patients (the paper's one CTA).

    Femorals, external and common iliacs of both sides, abdominal aorta and descending thoracic
    aorta, from the access (right common femoral, the root) to the aortic isthmus, whose last
    point heads straight up (+z) so that it meets an arch. Made once per seed (cached); the
    published patients all use `LOWER_BODY_SEED`. Returns fresh copies, safe to modify.
    """
    seed = _validate_seed(seed)
    return {
        v.name: Vessel(v.name, v.points_mm.copy(), v.radii_mm.copy(), v.parent)
        for v in _lower_body_cached(seed)
    }


def join_lower_body(
    lower_body: Mapping[str, Vessel], upper_body: Mapping[str, Vessel]
) -> tuple[dict[str, Vessel], float]:
    """Scale the shared lower body to a patient's arch and join the two (paper, "In silico environment").

    The whole lower section (points and radii) is scaled by `scale` = the arch's first radius over
    the descending aorta's last radius, then translated so that its last descending-aorta point is
    the arch's first point. Returns the joined vessels (canonical order) and `scale`.
    """
    for name in ("descending_thoracic_aorta", "abdominal_aorta", "right_common_femoral"):
        if name not in lower_body:
            raise ValueError(f"lower body has no {name!r}; it has {sorted(lower_body)}")
    if "aortic_arch" not in upper_body:
        raise ValueError(f"upper body has no 'aortic_arch'; it has {sorted(upper_body)}")
    overlap = sorted(set(lower_body) & set(upper_body))
    if overlap:
        raise ValueError(f"lower and upper body both define {overlap}")
    descending = lower_body["descending_thoracic_aorta"]
    arch = upper_body["aortic_arch"]
    scale = float(arch.radii_mm[0] / descending.radii_mm[-1])
    offset = arch.points_mm[0] - scale * descending.points_mm[-1]
    joined: dict[str, Vessel] = {}
    for vessel in lower_body.values():
        points = scale * vessel.points_mm + offset
        radii = scale * vessel.radii_mm
        if vessel.name == "descending_thoracic_aorta":
            points[-1], radii[-1] = arch.points_mm[0], arch.radii_mm[0]  # bit-exact junction
        joined[vessel.name] = Vessel(vessel.name, points, radii, vessel.parent)
    joined.update(upper_body)
    return {name: joined[name] for name in VESSEL_NAMES if name in joined}, scale


# ============================================================================ patient upper body
def _outward_normals(points: np.ndarray, plane_normal: np.ndarray) -> np.ndarray:
    """In-plane unit normals of a planar convex curve, pointing away from its inside (up at the top)."""
    tangents = np.gradient(points, axis=0)
    normals = np.cross(tangents, plane_normal)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    top = int(np.argmax(points[:, 2]))
    return normals if normals[top, 2] > 0 else -normals


def _crossing_z(origin: np.ndarray, direction: np.ndarray, radius: float) -> float:
    """z where a straight lead from a parent centerline point crosses the parent's lumen sphere."""
    return float(origin[2] + radius * direction[2])


def _place_bct(
    arch: Vessel, normals: np.ndarray, target_drop_mm: float, right_bias: np.ndarray
) -> tuple[int, np.ndarray]:
    """Arch index and take-off direction of the BCT so its origin lies `target_drop_mm` below the top.

    The origin is where the BCT centerline leaves the arch lumen, as `Vasculature.elevation_ratio`
    measures it. We walk from the apex down the ascending side until the nominal take-off (outward
    normal blended with +z and a rightward bias) reaches the drop, then tilt the take-off so that
    the drop is met exactly.
    """
    points, radii = arch.points_mm, arch.radii_mm
    top = float(np.max(points[:, 2] + radii))
    apex = int(np.argmax(points[:, 2]))
    last = len(points) - 1 - int(math.ceil(8.0 / BRANCH_SPACING_MM))

    def nominal(k: int) -> np.ndarray:
        return _unit(normals[k] + _Z + right_bias)

    chosen = None
    for k in range(apex, last + 1):
        drop = top - _crossing_z(points[k], nominal(k), float(radii[k]))
        if drop >= target_drop_mm:
            chosen = k
            break
    if chosen is None:
        raise RuntimeError(
            f"cannot place the BCT {target_drop_mm:.1f} mm below the arch top: the arch's ascending side "
            f"drops only {top - points[last, 2]:.1f} mm"
        )
    candidates = [chosen] if chosen == apex else [chosen - 1, chosen]
    best = None
    for k in candidates:
        u_nominal = nominal(k)
        u_z = (top - target_drop_mm - points[k, 2]) / float(radii[k])
        if not 0.3 <= u_z <= 1.0:
            continue
        horizontal = u_nominal - u_nominal[2] * _Z
        horizontal = _unit(horizontal) if np.linalg.norm(horizontal) > 1e-9 else _unit(right_bias)
        direction = math.sqrt(1.0 - u_z * u_z) * horizontal + u_z * _Z
        tilt = abs(u_z - u_nominal[2])
        if best is None or tilt < best[0]:
            best = (tilt, k, direction)
    if best is None:
        raise RuntimeError(f"cannot tilt the BCT take-off to meet a {target_drop_mm:.2f} mm drop")
    return best[1], best[2]


def _window(arc_mm: np.ndarray, start_mm: float, ramp_mm: float, end_ramp_mm: float) -> np.ndarray:
    """0 before `start_mm`, smooth (C1) rise to 1 over `ramp_mm`, smooth fall to 0 at the route's end."""
    total = float(arc_mm[-1])
    rise = np.clip((arc_mm - start_mm) / ramp_mm, 0.0, 1.0)
    fall = np.clip((total - arc_mm) / end_ramp_mm, 0.0, 1.0)
    return np.sin(0.5 * np.pi * rise) ** 2 * np.sin(0.5 * np.pi * fall) ** 2


@dataclass
class _CarotidRoute:
    """One side's CCA -> ICA route before splitting: dense baseline and unit undulation field."""

    dense: np.ndarray
    bifurcation_index: int
    undulation: np.ndarray

    def split(self, amplitude_mm: float) -> tuple[np.ndarray, np.ndarray]:
        """CCA and ICA points (resampled) with the undulations scaled to `amplitude_mm`."""
        curve = self.dense + amplitude_mm * self.undulation
        k = self.bifurcation_index
        return _resample(curve[: k + 1], BRANCH_SPACING_MM), _resample(curve[k:], BRANCH_SPACING_MM)


def _route_tortuosity(cca: np.ndarray, ica: np.ndarray) -> float:
    arc = _arc(cca)[-1] + _arc(ica)[-1]
    return float(arc / np.linalg.norm(ica[-1] - cca[0]))


def _solve_amplitude(route: _CarotidRoute, target: float) -> float:
    """Undulation amplitude (mm) at which the route's distance-metric tortuosity equals `target`."""
    baseline = _route_tortuosity(*route.split(0.0))
    if target < baseline:
        raise ValueError(
            f"requested tortuosity {target} is below this seed's undeformed carotid route ({baseline:.4f}); "
            f"ask for at least {baseline:.4f}"
        )
    low, high = 0.0, 4.0
    while _route_tortuosity(*route.split(high)) < target:
        high *= 1.6
        if high > 60.0:
            raise RuntimeError(f"tortuosity {target} not reachable with undulations under 60 mm")
    for _ in range(60):
        mid = 0.5 * (low + high)
        if _route_tortuosity(*route.split(mid)) < target:
            low = mid
        else:
            high = mid
    return 0.5 * (low + high)


def _carotid_route(
    draw: _Draw,
    side: str,
    origin: np.ndarray,
    direction: np.ndarray,
    lead_mm: float,
    bifurcation: np.ndarray,
    ica_rise_mm: float,
) -> _CarotidRoute:
    """Baseline CCA -> ICA centerline: lead out of the parent, up the neck, then the cervical ICA."""
    lateral_sign = -1.0 if side == "right" else 1.0
    lead_end = origin + lead_mm * _unit(direction)
    mid_cca = 0.5 * (lead_end + bifurcation) + np.array([lateral_sign * 2.0, 0.0, 0.0]) + draw.jitter(1.5)
    ica_control = [
        bifurcation + np.array([lateral_sign * 4.0, 5.0, 18.0]),
        bifurcation + np.array([lateral_sign * 2.0, 10.0, 45.0]) + draw.jitter(1.5),
        bifurcation + np.array([-lateral_sign * 2.0, 12.0, ica_rise_mm]) + draw.jitter(1.5),
    ]
    dense, knots = _lead_then_spline(origin, direction, lead_mm, [mid_cca, bifurcation, *ica_control], _Z)
    arc = _arc(dense)
    tangents = np.gradient(dense, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    lateral = np.array([1.0, 0.0, 0.0]) - tangents[:, :1] * tangents
    lateral /= np.linalg.norm(lateral, axis=1, keepdims=True)
    anteroposterior = np.cross(tangents, lateral)
    # Two smooth modes (a long bend and a shorter coil), each partly lateral and partly antero-
    # posterior, faded in after the origin and out before the skull base. Only their common
    # amplitude is solved; the seed fixes their shape.
    window = _window(arc, start_mm=lead_mm + 20.0, ramp_mm=35.0, end_ramp_mm=25.0)
    undulation = np.zeros_like(dense)
    for mode, (low, high, weight) in enumerate(((70.0, 95.0, 1.0), (32.0, 45.0, None))):
        wavelength = draw.uniform(f"{side}_undulation_{mode}_wavelength_mm", low, high)
        phase = 2.0 * math.pi * arc / wavelength + draw.uniform(
            f"{side}_undulation_{mode}_phase_rad", 0.0, 2 * math.pi
        )
        depth = draw.uniform(f"{side}_undulation_{mode}_depth_ratio", 0.3, 0.8)
        if weight is None:
            weight = draw.uniform(f"{side}_undulation_{mode}_weight", 0.25, 0.5)
        undulation += weight * (
            np.cos(phase)[:, None] * lateral + depth * np.sin(phase)[:, None] * anteroposterior
        )
    return _CarotidRoute(dense=dense, bifurcation_index=knots[2], undulation=window[:, None] * undulation)


def build_upper_body(
    seed: int, params: GeneratorParameters, attempt: int = 0
) -> tuple[dict[str, Vessel], dict[str, float]]:
    """One patient's aortic arch, ascending aorta, supra-aortic and neck vessels, in its arch frame.

    The frame has the arch apex (highest arch centerline point) at z = 0 and x = 0 at the
    mid-sagittal plane. `attempt` > 0 draws a fresh, still deterministic, set of random numbers
    (`default_rng((seed, attempt))`), used when an attempt's lumens touch away from junctions.
    Returns the vessels and the drawn quantities (for the metadata).
    """
    seed = _validate_seed(seed)
    builder = _UpperBody(_Draw(seed if attempt == 0 else (seed, attempt)), params)
    return builder.build(), builder.draw.record


class _UpperBody:
    """Builds the upper body stage by stage; the stages draw their random numbers in a fixed order."""

    def __init__(self, draw: _Draw, params: GeneratorParameters) -> None:
        self.draw, self.params = draw, params
        self.vessels: dict[str, Vessel] = {}

    def build(self) -> dict[str, Vessel]:
        self._diameters()
        self._arch()
        self._ascending_aorta()
        self._brachiocephalic_trunk()
        self._neck_landmarks()
        self._left_origins()
        for side in ("right", "left"):
            self._carotids(side)
        self._subclavians_and_vertebrals()
        return self.vessels

    def _diameters(self) -> None:
        """Diameters (mm), correlated within groups, clipped to the physiological ranges."""
        draw = self.draw
        self.dia = {
            name: draw.diameter(name, name)
            for name in (
                "aortic_isthmus",
                "distal_arch",
                "proximal_arch",
                "ascending_aorta",
                "aortic_sinus",
                "brachiocephalic_origin",
                "left_common_carotid_origin",
                "left_subclavian_origin",
                "right_subclavian_origin",
            )
        }
        neck_names = (
            "common_carotid",
            "carotid_bulb",
            "internal_carotid",
            "distal_cervical_ica",
            "external_carotid",
            "vertebral",
        )
        self.neck = {
            side: {name: draw.diameter(f"{side}_{name}", name) for name in neck_names}
            for side in ("right", "left")
        }
        self.r_lcca_origin = max(
            self.dia["left_common_carotid_origin"] / 2.0, 1.05 * self.neck["left"]["common_carotid"] / 2.0
        )
        self.r_rcca_origin = 1.1 * self.neck["right"]["common_carotid"] / 2.0  # funnel, not published

    def _arch(self) -> None:
        """Two quarter-ellipses in an oblique plane: from the isthmus (posterior-left) up over the apex
        and down toward the ascending aorta (anterior-right); LAO 30-45 degrees opens it."""
        draw, dia = self.draw, self.dia
        plane_angle = math.radians(draw.normal("arch_plane_angle_deg", 40.0, 7.0, 25.0, 55.0))
        across = np.array([math.cos(plane_angle), math.sin(plane_angle), 0.0])  # ascending -> descending
        apex = np.array([draw.normal("arch_apex_x_mm", 4.0, 3.0, -4.0, 12.0), 0.0, 0.0])
        half_width_desc = draw.normal("arch_half_width_descending_mm", 30.0, 3.0, 25.0, 36.0)
        half_width_asc = draw.normal("arch_half_width_ascending_mm", 30.0, 3.0, 25.0, 36.0)
        height_desc = half_width_desc * draw.normal("arch_aspect_descending", 1.05, 0.06, 0.95, 1.15)
        # Elevated arches are elongated on the ascending side (the arch elongates, and so elevates, with
        # age); the BCT is then placed along it to meet the ratio exactly (`_place_bct`).
        aspect_mean = ARCH_ASCENDING_ASPECT[self.params.arch_type]
        height_asc = half_width_asc * draw.normal(
            "arch_aspect_ascending", aspect_mean, 0.06, aspect_mean - 0.1, aspect_mean + 0.1
        )
        theta = np.linspace(0.0, math.pi, 4001)
        half_width = np.where(theta <= 0.5 * math.pi, half_width_desc, half_width_asc)
        height = np.where(theta <= 0.5 * math.pi, height_desc, height_asc)
        dense = (
            apex
            + (half_width * np.cos(theta))[:, None] * across
            - (height * (1.0 - np.sin(theta)))[:, None] * _Z
        )
        r_isthmus, r_distal = dia["aortic_isthmus"] / 2.0, dia["distal_arch"] / 2.0
        r_proximal, r_ascending = dia["proximal_arch"] / 2.0, dia["ascending_aorta"] / 2.0
        self.r_arch_end = 0.5 * (r_proximal + r_ascending)
        arch = _vessel(
            "aortic_arch",
            "descending_thoracic_aorta",
            dense,
            BRANCH_SPACING_MM,
            lambda arc, total: _profile(
                arc,
                [0.0, 0.45 * total, 0.75 * total, total],
                [r_isthmus, r_distal, r_proximal, self.r_arch_end],
            ),
        )
        top_z = arch.points_mm[int(np.argmax(arch.points_mm[:, 2])), 2]
        self.arch = Vessel(
            arch.name, arch.points_mm - np.array([0.0, 0.0, top_z]), arch.radii_mm, arch.parent
        )
        self.normals = _outward_normals(self.arch.points_mm, np.cross(across, _Z))
        self.vessels["aortic_arch"] = self.arch

    def _ascending_aorta(self) -> None:
        """From the arch's end down to the aortic root, which lies posterior-left of its top."""
        length = self.draw.normal("ascending_aorta_length_mm", 65.0, 7.0, 50.0, 80.0)
        top = self.arch.points_mm[-1]
        root = top + np.array([8.0, 8.0, -0.95 * length]) + self.draw.jitter(2.0)
        dense, _ = _spline(np.array([top, root]), -_Z, _unit(np.array([0.15, 0.25, -1.0])))
        r_ascending, r_sinus = self.dia["ascending_aorta"] / 2.0, self.dia["aortic_sinus"] / 2.0
        self.vessels["ascending_aorta"] = _vessel(
            "ascending_aorta",
            "aortic_arch",
            dense,
            AORTA_SPACING_MM,
            lambda arc, total: _profile(
                arc, [0.0, 0.4 * total, total], [self.r_arch_end, r_ascending, r_sinus]
            ),
            top,
        )

    def _brachiocephalic_trunk(self) -> None:
        """The BCT, placed on the arch so the measured elevation ratio equals the target exactly."""
        draw, arch = self.draw, self.arch
        if self.params.elevation_ratio is None:
            self.elevation = draw.uniform(
                "elevation_ratio_target", *ELEVATION_RATIO_DRAW[self.params.arch_type]
            )
        else:
            self.elevation = float(self.params.elevation_ratio)
            draw.record["elevation_ratio_target"] = self.elevation
        drop_mm = self.elevation * 2.0 * self.r_lcca_origin
        self.bct_index, takeoff = _place_bct(arch, self.normals, drop_mm, np.array([-0.35, -0.05, 0.0]))
        origin = arch.points_mm[self.bct_index]
        length = draw.normal("brachiocephalic_length_mm", *BCT_LENGTH_MM)
        tilt = math.radians(draw.normal("brachiocephalic_tilt_deg", 30.0, 7.0, 15.0, 45.0))
        self.bct_axis = _unit(np.array([-math.sin(tilt), 0.08, math.cos(tilt)]))  # up, right, a bit back
        self.bct_lead = float(arch.radii_mm[self.bct_index]) + 3.0
        end = origin + self.bct_lead * takeoff + (length - 3.0) * self.bct_axis
        dense, _ = _lead_then_spline(origin, takeoff, self.bct_lead, [end], self.bct_axis)
        r_bct = self.dia["brachiocephalic_origin"] / 2.0
        self.r_bct_end = max(0.88 * r_bct, 1.1 * self.r_rcca_origin)
        self.bct = _vessel(
            "brachiocephalic_trunk",
            "aortic_arch",
            dense,
            BRANCH_SPACING_MM,
            lambda arc, total: _profile(arc, [0.0, self.bct_lead, total], [r_bct, r_bct, self.r_bct_end]),
            origin,
        )
        self.vessels["brachiocephalic_trunk"] = self.bct
        draw.record["elevation_ratio_drop_mm"] = drop_mm

    def _neck_landmarks(self) -> None:
        """Carotid bifurcations (about C3-C4, 105-145 mm above the arch top), ICA rise to the skull base."""
        draw = self.draw
        right = np.array(
            [
                -draw.normal("right_bifurcation_lateral_mm", 30.0, 3.0, 24.0, 38.0),
                draw.normal("right_bifurcation_y_mm", 0.0, 4.0, -8.0, 8.0),
                draw.normal("right_bifurcation_height_mm", 125.0, 10.0, 105.0, 145.0),
            ]
        )
        left = np.array(
            [
                draw.normal("left_bifurcation_lateral_mm", 30.0, 3.0, 24.0, 38.0),
                draw.normal("left_bifurcation_y_mm", 0.0, 4.0, -8.0, 8.0),
                right[2] + draw.normal("left_bifurcation_height_offset_mm", 3.0, 5.0, -7.0, 13.0),
            ]
        )
        self.bifurcation = {"right": right, "left": left}
        self.ica_rise = {
            side: draw.normal(f"{side}_ica_rise_mm", 75.0, 8.0, 60.0, 90.0) for side in ("right", "left")
        }

    def _left_origins(self) -> None:
        """LCCA and LSA origins: normal, both on the arch beyond the BCT; bovine, LCCA from the BCT."""
        draw, arch, bct = self.draw, self.arch, self.bct
        gap_bct_lcca = draw.normal("origin_gap_bct_lcca_mm", 12.0, 2.0, 8.0, 16.0)
        gap_lcca_lsa = draw.normal("origin_gap_lcca_lsa_mm", 13.0, 2.0, 9.0, 18.0)
        bct_arc = float(arch.arc_length_mm[self.bct_index])
        if self.params.branching == "normal":
            k = _index_at_arc(arch, bct_arc - gap_bct_lcca)
            self.lcca_parent, self.lcca_origin = arch, arch.points_mm[k]
            self.lcca_direction = _unit(self.normals[k] + 1.5 * _Z + np.array([0.1, -0.3, 0.0]))
            self.lcca_lead = float(arch.radii_mm[k]) + 3.0
            lsa_index = _index_at_arc(arch, bct_arc - gap_bct_lcca - gap_lcca_lsa)
        else:
            k = _index_at_arc(bct, self.bct_lead)
            self.lcca_parent, self.lcca_origin = bct, bct.points_mm[k]
            self.lcca_direction = _unit(np.array([0.55, -0.35, 0.75]))  # up-left, in front of the LSA
            self.lcca_lead = 4.0 + float(bct.radii_mm[k])
            lsa_index = _index_at_arc(arch, bct_arc - gap_bct_lcca - 0.5 * gap_lcca_lsa)
        self.lsa_index = max(lsa_index, int(math.ceil(12.0 / BRANCH_SPACING_MM)))

    def _carotids(self, side: str) -> None:
        """CCA, ICA and ECA of one side, with undulations solved for the requested tortuosity."""
        if side == "right":
            origin, direction, lead = self.bct.points_mm[-1], _unit(self.bct_axis + 1.5 * _Z), 4.0
            parent, r_origin = self.bct.name, self.r_rcca_origin
        else:
            origin, direction, lead = self.lcca_origin, self.lcca_direction, self.lcca_lead
            parent, r_origin = self.lcca_parent.name, self.r_lcca_origin
        route = _carotid_route(
            self.draw, side, origin, direction, lead, self.bifurcation[side], self.ica_rise[side]
        )
        amplitude = _solve_amplitude(route, getattr(self.params, f"{side}_tortuosity"))
        self.draw.record[f"{side}_undulation_amplitude_mm"] = amplitude
        cca_points, ica_points = route.split(amplitude)
        cca_points[0] = origin
        ica_points[0] = cca_points[-1]
        sizes = self.neck[side]
        r_cca = sizes["common_carotid"] / 2.0
        r_bulb = max(sizes["carotid_bulb"] / 2.0, 1.05 * r_cca)
        r_ica = min(sizes["internal_carotid"] / 2.0, 0.92 * r_bulb)
        r_ica_distal = min(sizes["distal_cervical_ica"] / 2.0, r_ica)
        cca_arc, ica_arc = _arc(cca_points), _arc(ica_points)
        cca_radii = _profile(  # funnel at the origin, CCA, widening into the bulb
            cca_arc,
            [0.0, lead, lead + 15.0, max(cca_arc[-1] - 10.0, lead + 16.0), max(cca_arc[-1], lead + 17.0)],
            [r_origin, r_origin, r_cca, 0.97 * r_cca, 0.95 * r_bulb],
        )
        ica_radii = _profile(ica_arc, [0.0, 12.0, 30.0, ica_arc[-1]], [r_bulb, r_bulb, r_ica, r_ica_distal])
        cca = Vessel(f"{side}_common_carotid", cca_points, cca_radii, parent)
        ica = Vessel(f"{side}_internal_carotid", ica_points, ica_radii, cca.name)
        eca = _external_carotid(self.draw, side, cca, ica, sizes["external_carotid"])
        self.vessels.update({cca.name: cca, ica.name: ica, eca.name: eca})

    def _subclavians_and_vertebrals(self) -> None:
        draw, arch = self.draw, self.arch
        rise = draw.normal("left_subclavian_rise_mm", 28.0, 5.0, 18.0, 38.0)
        rsa = _subclavian(draw, "right", self.bct, self.dia["right_subclavian_origin"] / 2.0, self.r_bct_end)
        r_arch_at_lsa = float(arch.radii_mm[self.lsa_index])
        lsa = _subclavian(
            draw,
            "left",
            arch,
            self.dia["left_subclavian_origin"] / 2.0,
            r_arch_at_lsa,
            origin_index=self.lsa_index,
            normals=self.normals,
            rise_mm=rise,
        )
        self.vessels.update({rsa.name: rsa, lsa.name: lsa})
        vertebral_y = draw.normal("vertebral_y_mm", 25.0, 3.0, 19.0, 31.0)
        top_z = self.bifurcation["right"][2] + 35.0  # about C2
        for side, subclavian, offset in (("right", rsa, 15.0), ("left", lsa, r_arch_at_lsa + 22.0)):
            radius = self.neck[side]["vertebral"] / 2.0
            vertebral = _vertebral(draw, side, subclavian, offset, vertebral_y, top_z, radius)
            if self.params.include_vertebrals:
                self.vessels[vertebral.name] = vertebral


def _external_carotid(draw: _Draw, side: str, cca: Vessel, ica: Vessel, diameter_mm: float) -> Vessel:
    """ECA leaving the bifurcation anteromedially at the drawn angle to the ICA, then ascending."""
    lateral_sign = -1.0 if side == "right" else 1.0
    angle = math.radians(draw.normal(f"{side}_ica_eca_angle_deg", *ICA_ECA_ANGLE_DEG))
    ica_direction = initial_direction(ica)
    anteromedial = np.array([-lateral_sign * 0.5, -1.0, 0.2])
    toward = _unit(anteromedial - np.dot(anteromedial, ica_direction) * ica_direction)
    takeoff = math.cos(angle) * ica_direction + math.sin(angle) * toward
    bifurcation = cca.points_mm[-1]
    rise = draw.normal(f"{side}_eca_rise_mm", 55.0, 6.0, 42.0, 68.0)
    lead = 12.0
    lead_end = bifurcation + lead * takeoff
    control = [
        np.array([lead_end[0] + lateral_sign * 1.0, bifurcation[1] - 13.0, bifurcation[2] + 0.55 * rise]),
        bifurcation + np.array([lateral_sign * 4.0, -14.0, rise]) + draw.jitter(1.5),
    ]
    dense, _ = _lead_then_spline(bifurcation, takeoff, lead, control, _Z)
    r_eca = diameter_mm / 2.0
    return _vessel(
        f"{side}_external_carotid",
        cca.name,
        dense,
        BRANCH_SPACING_MM,
        lambda arc, total: _profile(arc, [0.0, total], [r_eca, 0.8 * r_eca]),
        bifurcation,
    )


def _subclavian(
    draw: _Draw,
    side: str,
    parent: Vessel,
    radius_mm: float,
    parent_radius_mm: float,
    origin_index: int | None = None,
    normals: np.ndarray | None = None,
    rise_mm: float = 0.0,
) -> Vessel:
    """Subclavian from the BCT end (right) or the arch (left), over the first rib to its lateral border."""
    lateral_sign = -1.0 if side == "right" else 1.0
    radius_mm = min(radius_mm, 0.9 * parent_radius_mm)
    end_lateral = draw.normal(f"{side}_subclavian_end_lateral_mm", 78.0, 5.0, 68.0, 88.0)
    if side == "right":
        origin = parent.points_mm[-1]
        takeoff = _unit(np.array([-1.0, 0.15, 0.45]))
        lead = 6.0
        top = origin + np.array([-22.0, 7.0, 10.0]) + draw.jitter(1.5)
    else:
        origin = parent.points_mm[origin_index]
        takeoff = _unit(normals[origin_index] + 1.5 * _Z + np.array([0.5, 0.35, 0.0]))
        lead = float(parent.radii_mm[origin_index]) + 3.0
        lead_end = origin + lead * takeoff
        top = np.array([lead_end[0] + 16.0, lead_end[1] + 8.0, lead_end[2] + rise_mm]) + draw.jitter(1.5)
    end_x = lateral_sign * max(end_lateral, lateral_sign * top[0] + 30.0)
    control = [
        top,
        np.array([0.5 * (top[0] + end_x), top[1] + 4.0, top[2] + 2.0]),
        np.array([end_x, top[1] + 3.0, top[2] - 12.0]) + draw.jitter(1.5),
    ]
    dense, _ = _lead_then_spline(origin, takeoff, lead, control, _unit(np.array([lateral_sign, 0.0, -0.35])))
    return _vessel(
        f"{side}_subclavian",
        parent.name,
        dense,
        BRANCH_SPACING_MM,
        lambda arc, total: _profile(arc, [0.0, lead, total], [radius_mm, radius_mm, 0.8 * radius_mm]),
        origin,
    )


def _vertebral(
    draw: _Draw,
    side: str,
    subclavian: Vessel,
    offset_mm: float,
    y_mm: float,
    top_z_mm: float,
    radius_mm: float,
) -> Vessel:
    """Vertebral artery: up from the subclavian's first part into the transverse foramina to C2."""
    lateral_sign = -1.0 if side == "right" else 1.0
    index = _index_at_arc(subclavian, offset_mm)
    origin = subclavian.points_mm[index]
    x = lateral_sign * draw.normal(f"{side}_vertebral_lateral_mm", 16.0, 2.0, 12.0, 20.0)
    takeoff = _unit(np.array([-lateral_sign * 0.2, 0.45, 1.0]))
    lead = float(subclavian.radii_mm[index]) + 3.0
    lead_end = origin + lead * takeoff
    foramen_z = max(lead_end[2] + 35.0, 70.0)
    control = [
        np.array([0.5 * (lead_end[0] + x), 0.5 * (lead_end[1] + y_mm), lead_end[2] + 18.0]),
        np.array([x, y_mm, foramen_z]),
        np.array([x, y_mm + 2.0, top_z_mm]) + draw.jitter(1.0),
    ]
    dense, _ = _lead_then_spline(origin, takeoff, lead, control, _Z)
    return _vessel(
        f"{side}_vertebral",
        subclavian.name,
        dense,
        BRANCH_SPACING_MM,
        lambda arc, total: _profile(arc, [0.0, total], [radius_mm, 0.85 * radius_mm]),
        origin,
    )


# ============================================================================ the whole patient
def _round_vessels(vessels: Mapping[str, Vessel], offset: np.ndarray) -> dict[str, Vessel]:
    return {
        name: Vessel(
            name,
            np.round(v.points_mm - offset, ROUND_DECIMALS) + 0.0,
            np.round(v.radii_mm, ROUND_DECIMALS) + 0.0,
            v.parent,
        )
        for name, v in vessels.items()
    }


def _jsonable(value: object) -> object:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, float | np.floating):
        return round(float(value), 4)
    return value


def find_lumen_overlaps(
    vasculature: Vasculature,
    junction_zone_mm: float = JUNCTION_ZONE_MM,
    min_gap_mm: float = MIN_LUMEN_GAP_MM,
) -> list[tuple[str, str, float]]:
    """Pairs of vessels whose lumens come closer than `min_gap_mm` anywhere away from a junction.

    Lumens are the spheres of each centerline point's radius. Near a junction (a child's first
    point) contact is expected, so points within (parent radius + child radius + `junction_zone_mm`)
    of any junction of either vessel are ignored. Returns (vessel, vessel, smallest gap mm) for
    each offending pair; an empty list means the tree has no shortcuts between lumens.
    """
    vessels = vasculature.vessels
    zones: dict[str, list[tuple[np.ndarray, float]]] = {name: [] for name in vessels}
    for vessel in vessels.values():
        if vessel.parent is None:
            continue
        k = vasculature.attach_index[vessel.name]
        reach = float(vessels[vessel.parent].radii_mm[k]) + float(vessel.radii_mm[0]) + junction_zone_mm
        zones[vessel.name].append((vessel.points_mm[0], reach))
        zones[vessel.parent].append((vessel.points_mm[0], reach))
    boxes = {
        name: (v.points_mm.min(axis=0) - v.radii_mm.max(), v.points_mm.max(axis=0) + v.radii_mm.max())
        for name, v in vessels.items()
    }
    overlaps = []
    names = list(vessels)
    for i, first in enumerate(names):
        for second in names[i + 1 :]:
            (low_a, high_a), (low_b, high_b) = boxes[first], boxes[second]
            if np.any(high_a + min_gap_mm < low_b) or np.any(high_b + min_gap_mm < low_a):
                continue
            a, b = vessels[first], vessels[second]
            keep_a, keep_b = np.ones(len(a.points_mm), bool), np.ones(len(b.points_mm), bool)
            for center, reach in zones[first] + zones[second]:
                keep_a &= np.linalg.norm(a.points_mm - center, axis=1) > reach
                keep_b &= np.linalg.norm(b.points_mm - center, axis=1) > reach
            if not keep_a.any() or not keep_b.any():
                continue
            reach_max = float(a.radii_mm.max() + b.radii_mm.max() + min_gap_mm)
            tree = cKDTree(b.points_mm[keep_b])
            distance, nearest = tree.query(a.points_mm[keep_a], distance_upper_bound=reach_max)
            close = np.isfinite(distance)
            if not close.any():
                continue
            gaps = distance[close] - a.radii_mm[keep_a][close] - b.radii_mm[keep_b][nearest[close]]
            if float(gaps.min()) < min_gap_mm:
                overlaps.append((first, second, float(gaps.min())))
    return overlaps


def generate_vasculature(
    seed: int, params: GeneratorParameters | None = None, name: str | None = None
) -> Vasculature:
    """A complete femoral-to-carotid vasculature for `seed` and `params` (defaults: type I, normal).

    The shared lower body (`LOWER_BODY_SEED`) is scaled and joined to this seed's arch, then the
    frame is shifted so the aortic bifurcation has y = z = 0. The result is checked against the
    request (measured arch type, tortuosities within 0.005); metadata records the generator
    version, seed, parameters, scale of the lower body and every drawn quantity.
    """
    seed = _validate_seed(seed)
    if params is None:
        params = GeneratorParameters()
    if not isinstance(params, GeneratorParameters):
        raise ValueError(f"params must be a GeneratorParameters, got {type(params).__name__}")
    overlaps: list[tuple[str, str, float]] = []
    for attempt in range(MAX_ATTEMPTS):
        vasculature = _assemble(seed, params, attempt, name)
        overlaps = find_lumen_overlaps(vasculature)
        if not overlaps:
            _check_against_request(vasculature, params)
            return vasculature
    worst = min(overlaps, key=lambda item: item[2])
    raise RuntimeError(
        f"seed {seed} with {params}: after {MAX_ATTEMPTS} draws the lumens of {worst[0]} and {worst[1]} "
        f"still come {worst[2]:.2f} mm close away from any junction; lower the requested tortuosity"
    )


def _assemble(seed: int, params: GeneratorParameters, attempt: int, name: str | None) -> Vasculature:
    """One attempt: the patient's upper body joined to the scaled shared lower body, rounded."""
    upper, drawn = build_upper_body(seed, params, attempt)
    joined, scale = join_lower_body(build_shared_lower_body(LOWER_BODY_SEED), upper)
    bifurcation = joined["abdominal_aorta"].points_mm[0]
    vessels = _round_vessels(joined, np.array([0.0, bifurcation[1], bifurcation[2]]))
    metadata = {
        "generator": GENERATOR_NAME,
        "generator_version": GENERATOR_VERSION,
        "seed": seed,
        "attempt": attempt,
        "parameters": params.to_dict(),
        "lower_body": {"seed": LOWER_BODY_SEED, "scale": scale},
        "drawn": drawn,
    }
    return Vasculature(
        name=name or f"generated-{seed}",
        vessels=vessels,
        arch_type=params.arch_type,
        branching=params.branching,
        metadata=_jsonable(metadata),
        source=f"{GENERATOR_NAME}(seed={seed})",
    )


def _check_against_request(vasculature: Vasculature, params: GeneratorParameters) -> None:
    """Fail loudly if the solved geometry does not measure as requested (a generator bug)."""
    measured_type = vasculature.measured_arch_type()
    if measured_type != params.arch_type:
        raise RuntimeError(
            f"{vasculature.source}: requested arch type {params.arch_type}, measured {measured_type} "
            f"(elevation ratio {vasculature.elevation_ratio():.3f})"
        )
    for side in ("right", "left"):
        measured = vasculature.tortuosity(side)
        target = getattr(params, f"{side}_tortuosity")
        if abs(measured - target) > 0.005:
            raise RuntimeError(
                f"{vasculature.source}: {side} tortuosity measured {measured:.4f}, requested {target:.4f}"
            )
