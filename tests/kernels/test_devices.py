"""Device descriptions (`kernels/devices.py`): per-node sections, with and without a soft distal segment."""

import math

import numpy as np
import pytest

from kernels.devices import guidewire_035, neuron_max_088
from kernels.rod_solver import RodModel


def test_without_a_distal_segment_every_node_has_the_shaft_section_exactly():
    for spec in (guidewire_035(), neuron_max_088()):
        section = spec.node_sections(spec.node_material_coordinates())
        for key in ("bending_stiffness", "axial_stiffness", "torsional_stiffness", "linear_density"):
            assert np.array_equal(section[key], np.full(spec.num_nodes, getattr(spec, key))), (spec.name, key)
        assert np.array_equal(section["outer_radius_mm"], np.full(spec.num_nodes, spec.outer_radius_mm))


def test_a_soft_distal_segment_covers_the_nodes_within_its_length_of_the_tip():
    # stEVE's J-shaped wire: a 0.7 mm tip at 17 MPa on a 0.89 mm shaft at 80 MPa
    wire = guidewire_035(distal_length_mm=15.0, distal_outer_diameter_mm=0.7, distal_youngs_modulus_kpa=17e3)
    s = wire.node_material_coordinates()
    section = wire.node_sections(s)
    distal = wire.length_mm - s < 15.0
    assert distal.sum() == 15 and distal[-1] and not distal[:-15].any(), np.flatnonzero(distal)
    expected = 17e3 * math.pi * 0.35**4 / 4.0
    assert np.allclose(section["bending_stiffness"][distal], expected, rtol=1e-12)
    assert np.allclose(section["bending_stiffness"][~distal], wire.bending_stiffness, rtol=1e-12)
    assert np.allclose(section["outer_radius_mm"][distal], 0.35) and np.allclose(
        section["linear_density"][distal], wire.density_kg_per_mm3 * math.pi * 0.35**2
    )
    model = RodModel(wire=wire)  # the solver's per-node arrays carry it
    assert np.allclose(model.node_EI.numpy()[model.device_slice(1)], section["bending_stiffness"])
    assert np.allclose(model.node_radius.numpy()[model.device_slice(1)], section["outer_radius_mm"])


def test_a_distal_segment_is_validated_by_name():
    with pytest.raises(ValueError, match=r"distal_outer_diameter_mm = 1.2 is invalid; must be None or in \(inner"):
        guidewire_035(distal_length_mm=10.0, distal_outer_diameter_mm=1.2)
    with pytest.raises(ValueError, match="distal_length_mm = 2000.0 is invalid"):
        guidewire_035(distal_length_mm=2000.0)
    with pytest.raises(ValueError, match="distal_youngs_modulus_kpa = -1.0 is invalid"):
        guidewire_035(distal_length_mm=10.0, distal_youngs_modulus_kpa=-1.0)
