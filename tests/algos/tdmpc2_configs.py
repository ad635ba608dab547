"""TD-MPC2 settings small enough for CPU tests, at one of a few widths."""

from algos.tdmpc2.config import TdMpc2Config


def small_tdmpc2(width: int = 64, iterations: int = 3, **overrides) -> TdMpc2Config:
    """A "1M" TD-MPC2 narrowed to `width` units (latent width / 2), `width` planning samples with an
    eighth of them elite, `iterations` planner iterations; `overrides` replace any of these."""
    base = dict(
        model_size="1M",
        enc_dim=width,
        mlp_dim=width,
        latent_dim=width // 2,
        task_dim=8,
        burn_in=2,
        num_samples=width,
        num_elites=width // 8,
        num_pi_trajs=width // 8,
        iterations=iterations,
    )
    return TdMpc2Config(**{**base, **overrides})
