"""Rod solver against PyElastica on static tip loads (`kernels/elastica_crosscheck.py`), one test per case.

PyElastica is a dev dependency: if it is missing the tests fail (not skip), saying how to install it.
"""

import pytest

from kernels.elastica_crosscheck import CROSSCHECK_CASES, require_pyelastica

# A genuine discrepancy of our solver, kept visible rather than loosened: for a load normal to the
# J-tip plane our tip is ~3.6% of L from PyElastica (which agrees with the Kirchhoff rod to 0.02%).
# Strict, so the test turns red (XPASS) once the solver is fixed and this marker must go.
KNOWN_DISCREPANCIES = {
    "jtip_out_of_plane_load": "rest turning vectors are lagged in the position solve; their position "
    "dependence never reaches the bending forces, so torque about the shaft is not balanced (see the "
    "module docstring)",
}


@pytest.fixture(scope="module")
def pyelastica():
    try:
        return require_pyelastica()
    except ImportError as exc:
        pytest.fail(str(exc), pytrace=False)


@pytest.mark.parametrize(
    "name",
    [
        pytest.param(name, marks=pytest.mark.xfail(strict=True, reason=KNOWN_DISCREPANCIES[name]))
        if name in KNOWN_DISCREPANCIES
        else name
        for name in CROSSCHECK_CASES
    ],
)
def test_crosscheck_case(pyelastica, name):
    result = CROSSCHECK_CASES[name]()
    assert result.passed, (
        f"{name}: |tip_ours - tip_pyelastica| / L = {result.error:.4g} > tolerance {result.tolerance:g} "
        f"({result.detail})"
    )
