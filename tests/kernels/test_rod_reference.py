"""Rod solver against reference beam solutions (`kernels/reference_cases.py`), one test per case."""

import pytest

from kernels.reference_cases import BEAM_CASES


@pytest.mark.parametrize("name", list(BEAM_CASES))
def test_reference_case(name):
    result = BEAM_CASES[name]()
    assert result.passed, f"{name}: error {result.error:.3g} > tolerance {result.tolerance:g} ({result.detail})"
