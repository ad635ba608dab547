"""The CPU/CUDA parity criterion tells rounding from a change of the mechanics.

`scripts/gpu_check.py` judges another device's parity trajectory against the CPU's own drift under
rounding-size moves of the state (`validation.parity.envelope_ratios`), because the pushed rods of
the parity scenario buckle chaotically and no two devices follow one trajectory for long. Here the
"other device" is the CPU itself: one more rounding-size move (a noise pattern the envelope was
not built from) must pass after the first step, and a 10% change of the friction coefficient,
a defect of the kind the check exists to catch, must fail it.
"""

from validation.parity import FIRST_STEP_RATIO, ROUNDING_EPS_MM, envelope_ratios, rounding_runs, run_parity

UNSEEN_NOISE_SEED = 7  # not in validation.parity.ROUNDING_SEEDS


def test_first_step_ratio_passes_rounding_and_fails_a_friction_change():
    base, _ = run_parity("cpu", steps=1)
    envelope = rounding_runs(steps=1)
    rounded, _ = run_parity("cpu", ROUNDING_EPS_MM, steps=1, noise_seed=UNSEEN_NOISE_SEED)
    changed, _ = run_parity("cpu", steps=1, rod_options={"friction": 0.11})  # default 0.1
    rounding_ratio = envelope_ratios(rounded, base, envelope)[0].max()
    defect_ratio = envelope_ratios(changed, base, envelope)[0].max()
    assert rounding_ratio <= FIRST_STEP_RATIO, (
        f"a {ROUNDING_EPS_MM} mm move of the state gives a first-step ratio of {rounding_ratio:.3g} "
        f"(limit {FIRST_STEP_RATIO}): the criterion would fail a device for rounding"
    )
    assert defect_ratio > FIRST_STEP_RATIO, (
        f"friction 0.11 instead of 0.1 gives a first-step ratio of only {defect_ratio:.3g} "
        f"(limit {FIRST_STEP_RATIO}): the criterion would pass a changed mechanics"
    )
