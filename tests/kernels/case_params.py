"""Pytest parameters for a table of reference cases, the documented known failures marked strict xfail."""

import pytest


def case_params(cases, known_failures: dict[str, str]) -> list:
    """One parameter per case name; a known failure must keep failing (strict), so a fix is noticed."""
    return [
        pytest.param(name, marks=pytest.mark.xfail(strict=True, reason=known_failures[name]))
        if name in known_failures
        else name
        for name in cases
    ]
