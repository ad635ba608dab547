"""SAC learns (`algos/training.py` + `algos/sac/`): on a small real task it clearly beats random actions.

Configuration `configs/experiment/learn_test.yaml`: patient P01, task A3R started within 40 mm
of the target, 20-step episodes, small networks, many updates per exploration step. Both the
trained agent (deterministic mean action) and uniform random actions run the same fixed
evaluation episodes (same seed), so the comparison is paired.
"""

from algos.evaluation import RandomPolicy, evaluate
from algos.registry import make_agent
from algos.training import compose_config, env_config_from_config, make_env, train

#: Required lead of the trained agent over random actions on the same episodes: success rate (5 more
#: successes in 32 episodes) and path ratio. Measured at seed 0: 0.906 vs 0.031 and 0.87 vs -0.16
#: (over seeds 0-6 one of seven runs stays below the margin: learn_test.yaml has the numbers).
SUCCESS_MARGIN = 0.15
PATH_RATIO_MARGIN = 0.25


def test_sac_beats_random_actions_on_short_a3r(tmp_path):
    cfg = compose_config(["experiment=learn_test", f"run_dir={tmp_path}", "logger.console=false"])
    result = train(cfg)
    trained = result["eval"]["all"]
    training = cfg["training"]
    agent = make_agent("sac", cfg["algo"]["agent"], obs_dim=30, action_dim=4, num_tasks=5)
    env = make_env(env_config_from_config(cfg), training["eval_num_envs"], "cpu", 0, agent)
    random = evaluate(env, RandomPolicy(4, seed=0), training["eval_episodes"], training["eval_seed"])["all"]
    assert trained["episodes"] == random["episodes"] == training["eval_episodes"], (trained, random)
    lead = trained["success_rate"] - random["success_rate"]
    assert lead >= SUCCESS_MARGIN, (
        f"trained success rate {trained['success_rate']:.3f} vs random {random['success_rate']:.3f}: "
        f"lead {lead:.3f}, expected >= {SUCCESS_MARGIN} "
        f"(path ratio {trained['path_ratio']:.3f} vs {random['path_ratio']:.3f})"
    )
    path_lead = trained["path_ratio"] - random["path_ratio"]
    assert path_lead >= PATH_RATIO_MARGIN, (
        f"trained path ratio {trained['path_ratio']:.3f} vs random {random['path_ratio']:.3f}: "
        f"lead {path_lead:.3f}, expected >= {PATH_RATIO_MARGIN}"
    )
