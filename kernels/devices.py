"""Static descriptions of the two coaxial devices: the guide catheter (outer) and the guidewire (inner).

Units are those of the whole project: millimetres, seconds, kilograms. Stresses are therefore in
kg/(mm s^2) = kPa, so E = 43 MPa is written `43e3`; stiffnesses come out as EI in kg mm^3/s^2
(= 1e-3 N mm^2... i.e. 1 N mm^2 = 1e3 kg mm^3/s^2) and forces in kg mm/s^2 = mN.

Section properties follow Euler-Bernoulli / Saint-Venant for circular sections, hollow where an
inner diameter is given: A = pi (ro^2 - ri^2), I = pi (ro^4 - ri^4) / 4, J = 2 I, G = E / (2 (1 + nu)).

The defaults are the paper's devices (Robertshaw et al. 2025, Data collection): a Neuron MAX 088
guide catheter (0.088" = 2.24 mm inner, 0.1" = 2.54 mm outer diameter, E = 47 MPa, 160 nodes) and a
0.035" (0.89 mm) guidewire (E = 43 MPa, 120 nodes) with stEVE's J-tip (72 degrees, 12.1 mm radius).

Node placement (`node_material_coordinates`). Nodes are Lagrangian: fixed material points numbered
from the proximal end (index 0) to the distal tip (index N-1). With the paper's node counts spread
uniformly, a 1,500 mm wire would have 12.6 mm spacing, too coarse for a 15 mm J-tip and 2-3 mm
carotid lumens. So, as BeamAdapter does, spacing is fine at the distal tip (`tip_spacing_mm` over
`fine_length_mm`), then grows geometrically (`growth`) up to whatever uniform shaft spacing makes
the N nodes span the device. The proximal shaft is mostly outside the patient or inside the
catheter, where coarse spacing costs no fidelity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from kernels.checks import require_valid

INCH_MM = 25.4


@dataclass(frozen=True)
class DeviceSpec:
    """Material, geometry and discretisation of one elastic device (all lengths in mm)."""

    name: str
    length_mm: float
    num_nodes: int
    outer_diameter_mm: float
    inner_diameter_mm: float
    youngs_modulus_kpa: float
    poisson_ratio: float
    density_kg_per_mm3: float
    tip_angle_deg: float = 0.0
    tip_radius_mm: float = 0.0
    tip_spacing_mm: float = 1.0
    fine_length_mm: float = 20.0
    growth: float = 1.15
    #: A softer, thinner distal segment of this length (mm from the tip; 0: none), as guidewires are
    #: made (a tapered core under the tip coil) and as stEVE's J-shaped wire models it (a 15 mm tip of
    #: 0.7 mm at E 17 MPa on a 0.89 mm, 80 MPa shaft). None: the shaft's value.
    distal_length_mm: float = 0.0
    distal_outer_diameter_mm: float | None = None
    distal_youngs_modulus_kpa: float | None = None

    def __post_init__(self) -> None:
        checks = [
            ("length_mm", self.length_mm > 0, "> 0"),
            ("num_nodes", self.num_nodes >= 4, ">= 4"),
            ("outer_diameter_mm", self.outer_diameter_mm > 0, "> 0"),
            (
                "inner_diameter_mm",
                0 <= self.inner_diameter_mm < self.outer_diameter_mm,
                f"in [0, outer_diameter_mm={self.outer_diameter_mm})",
            ),
            ("youngs_modulus_kpa", self.youngs_modulus_kpa > 0, "> 0"),
            ("poisson_ratio", -1.0 < self.poisson_ratio < 0.5, "in (-1, 0.5)"),
            ("density_kg_per_mm3", self.density_kg_per_mm3 > 0, "> 0"),
            ("tip_angle_deg", 0 <= self.tip_angle_deg <= 270, "in [0, 270]"),
            ("tip_radius_mm", self.tip_angle_deg == 0 or self.tip_radius_mm > 0, "> 0 for a curved tip"),
            ("tip_spacing_mm", self.tip_spacing_mm > 0, "> 0"),
            ("fine_length_mm", self.fine_length_mm >= 0, ">= 0"),
            ("growth", 1.0 <= self.growth <= 2.0, "in [1, 2]"),
            (
                "num_nodes",
                self.tip_spacing_mm * (self.num_nodes - 1) <= self.length_mm,
                f"such that (num_nodes - 1) x tip_spacing_mm={self.tip_spacing_mm} <= length_mm={self.length_mm}",
            ),
            ("distal_length_mm", 0 <= self.distal_length_mm < self.length_mm, f"in [0, length_mm={self.length_mm})"),
            (
                "distal_outer_diameter_mm",
                self.distal_outer_diameter_mm is None
                or self.inner_diameter_mm < self.distal_outer_diameter_mm <= self.outer_diameter_mm,
                f"None or in (inner_diameter_mm={self.inner_diameter_mm}, outer_diameter_mm={self.outer_diameter_mm}]",
            ),
            (
                "distal_youngs_modulus_kpa",
                self.distal_youngs_modulus_kpa is None or self.distal_youngs_modulus_kpa > 0,
                "None or > 0",
            ),
        ]
        require_valid(f"DeviceSpec {self.name!r}: ", checks, self)

    # --------------------------------------------------------------- section properties
    @property
    def outer_radius_mm(self) -> float:
        return 0.5 * self.outer_diameter_mm

    @property
    def area_mm2(self) -> float:
        ro, ri = 0.5 * self.outer_diameter_mm, 0.5 * self.inner_diameter_mm
        return math.pi * (ro**2 - ri**2)

    @property
    def second_moment_mm4(self) -> float:
        ro, ri = 0.5 * self.outer_diameter_mm, 0.5 * self.inner_diameter_mm
        return math.pi * (ro**4 - ri**4) / 4.0

    @property
    def shear_modulus_kpa(self) -> float:
        return self.youngs_modulus_kpa / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def axial_stiffness(self) -> float:
        """EA in kg mm/s^2 (mN)."""
        return self.youngs_modulus_kpa * self.area_mm2

    @property
    def bending_stiffness(self) -> float:
        """EI in kg mm^3/s^2 (mN mm^2)."""
        return self.youngs_modulus_kpa * self.second_moment_mm4

    @property
    def torsional_stiffness(self) -> float:
        """GJ with J = 2 I (circular section), in kg mm^3/s^2."""
        return self.shear_modulus_kpa * 2.0 * self.second_moment_mm4

    @property
    def linear_density(self) -> float:
        """Mass per length, kg/mm."""
        return self.density_kg_per_mm3 * self.area_mm2

    @property
    def tip_arc_length_mm(self) -> float:
        return math.radians(self.tip_angle_deg) * self.tip_radius_mm

    # --------------------------------------------------------------- per-node sections
    def node_sections(self, s_mm: np.ndarray) -> dict[str, np.ndarray]:
        """Section properties at material coordinates `s_mm` (N,): the shaft's, or the distal
        segment's within `distal_length_mm` of the tip. Keys: outer_radius_mm, axial_stiffness,
        bending_stiffness, torsional_stiffness, linear_density (units as the scalar properties)."""
        s_mm = np.asarray(s_mm, dtype=np.float64)
        distal = (self.length_mm - s_mm) < self.distal_length_mm
        outer = np.where(distal, self.distal_outer_diameter_mm or self.outer_diameter_mm, self.outer_diameter_mm)
        youngs = np.where(distal, self.distal_youngs_modulus_kpa or self.youngs_modulus_kpa, self.youngs_modulus_kpa)
        ro, ri = 0.5 * outer, 0.5 * self.inner_diameter_mm
        area = math.pi * (ro**2 - ri**2)
        second_moment = math.pi * (ro**4 - ri**4) / 4.0
        shear = youngs / (2.0 * (1.0 + self.poisson_ratio))
        return {
            "outer_radius_mm": ro,
            "axial_stiffness": youngs * area,
            "bending_stiffness": youngs * second_moment,
            "torsional_stiffness": shear * 2.0 * second_moment,
            "linear_density": self.density_kg_per_mm3 * area,
        }

    # --------------------------------------------------------------- discretisation
    def node_material_coordinates(self) -> np.ndarray:
        """Arc-length position of every node from the proximal end, (N,) ascending, last = length."""
        n_seg = self.num_nodes - 1

        def spacings(shaft: float) -> np.ndarray:
            out, h, covered = [], self.tip_spacing_mm, 0.0
            for _ in range(n_seg):
                out.append(min(h, shaft) if covered >= self.fine_length_mm else self.tip_spacing_mm)
                covered += out[-1]
                if covered >= self.fine_length_mm:
                    h = min(h * self.growth, shaft)
            return np.asarray(out)  # from the tip backwards

        lo, hi = self.tip_spacing_mm, self.length_mm
        for _ in range(200):  # bisection on the uniform shaft spacing
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if spacings(mid).sum() < self.length_mm else (lo, mid)
        h = spacings(hi)
        h *= self.length_mm / h.sum()
        from_tip = np.concatenate([[0.0], np.cumsum(h)])
        return (self.length_mm - from_tip)[::-1].copy()

    def rest_curvature_per_node(self, s_mm: np.ndarray) -> np.ndarray:
        """Rest curvature density (1/mm) per node so that the turning angles sum to the tip angle.

        Each node owns the dual cell half-way to its neighbours; its rest turning angle is the
        curvature 1/tip_radius times the part of that cell lying on the curved distal arc.
        """
        if self.tip_angle_deg == 0:
            return np.zeros_like(s_mm)
        start = self.length_mm - self.tip_arc_length_mm
        lo = np.concatenate([[s_mm[0]], 0.5 * (s_mm[1:] + s_mm[:-1])])
        hi = np.concatenate([0.5 * (s_mm[1:] + s_mm[:-1]), [s_mm[-1]]])
        overlap = np.clip(hi, start, None) - np.clip(lo, start, None)
        turning = overlap / self.tip_radius_mm
        turning[0] = turning[-1] = 0.0  # end nodes carry no bending
        dual = hi - lo
        # Turning lost at the end node is moved onto its neighbour so the total is exact.
        lost = math.radians(self.tip_angle_deg) - turning.sum()
        turning[-2] += lost
        return turning / np.where(dual > 0, dual, 1.0)


def neuron_max_088(**overrides) -> DeviceSpec:
    """Penumbra Neuron MAX 088 guide catheter, as in the paper (E = 47 MPa, 160 nodes)."""
    spec = DeviceSpec(
        name="guide_catheter",
        length_mm=1000.0,
        num_nodes=160,
        outer_diameter_mm=0.100 * INCH_MM,
        inner_diameter_mm=0.088 * INCH_MM,
        youngs_modulus_kpa=47e3,
        poisson_ratio=0.3,
        density_kg_per_mm3=1.1e-6,  # polymer shaft (Pebax/PTFE), ~1100 kg/m^3
        tip_spacing_mm=1.0,
        fine_length_mm=30.0,
        growth=1.12,
    )
    return replace(spec, **overrides)


def guidewire_035(**overrides) -> DeviceSpec:
    """0.035" guidewire with stEVE's J-tip (72 deg, 12.1 mm), E = 43 MPa, 120 nodes (the paper)."""
    spec = DeviceSpec(
        name="guidewire",
        length_mm=1500.0,
        num_nodes=120,
        outer_diameter_mm=0.035 * INCH_MM,
        inner_diameter_mm=0.0,
        youngs_modulus_kpa=43e3,
        poisson_ratio=0.3,
        density_kg_per_mm3=6.5e-6,  # nitinol core, ~6,500 kg/m^3
        tip_angle_deg=72.0,
        tip_radius_mm=12.1,
        tip_spacing_mm=1.0,
        fine_length_mm=24.0,
        growth=1.15,
    )
    return replace(spec, **overrides)
