"""Rod solver against reference beam solutions (`kernels/reference_cases.py`), one test per case."""

import pytest

from kernels.reference_cases import BEAM_CASES


@pytest.mark.parametrize("name", list(BEAM_CASES))
def test_reference_case(name):
    result = BEAM_CASES[name]()
    assert result.passed, f"{name}: error {result.error:.3g} > tolerance {result.tolerance:g} ({result.detail})"


def test_rayleigh_damping_holds_over_several_newton_iterations(monkeypatch):
    """The damping force (not only its stiffness) is in the gradient: a second Newton iteration keeps it.

    From the sub-step's start the displacement is zero, so one iteration sees only the damped
    Hessian; later iterations would undo the damping if the gradient lacked its term.
    """
    import functools

    import kernels.reference_cases as reference_cases

    monkeypatch.setattr(
        reference_cases, "RodSolverConfig", functools.partial(reference_cases.RodSolverConfig, newton_iterations=2)
    )
    result = reference_cases.rayleigh_damping_decay()
    assert result.passed, f"error {result.error:.3g} > tolerance {result.tolerance:g} ({result.detail})"
