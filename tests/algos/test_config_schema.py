"""The Hydra schemas of the settings dataclasses (algos/config_schema.py): the configs' defaults are
the dataclasses' own, every setting is a key, and bad keys and types are refused by name."""

from dataclasses import replace

import pytest
from hydra.errors import ConfigCompositionException

from algos.sac.agent import SACConfig
from algos.tdmpc2.config import TdMpc2Config
from algos.training import TrainSettings, compose_config, env_config_from_config, settings_from_config
from envs.config import EnvConfig
from envs.tasks import TASK_NAMES


def test_composed_defaults_are_the_dataclasses_defaults():
    sac = compose_config(["algo=sac", "run_dir=unused"])
    assert SACConfig.from_dict(sac["algo"]["agent"]) == SACConfig(), sac["algo"]["agent"]
    tdmpc2 = compose_config(["algo=tdmpc2", "run_dir=unused"])
    assert TdMpc2Config.from_dict(tdmpc2["algo"]["agent"]) == TdMpc2Config(), tdmpc2["algo"]["agent"]
    assert env_config_from_config(sac) == EnvConfig(tasks=tuple(TASK_NAMES)), sac["env"]["options"]
    schedule = {key: sac["algo"][key] for key in ("heatup_steps", "updates_per_step", "batch_size")}
    expected = TrainSettings(total_steps=sac["training"]["total_steps"], **schedule)
    assert settings_from_config(sac) == expected, (sac["training"], sac["replay"])


def test_every_setting_is_a_key_without_plus():
    cfg = compose_config(["run_dir=unused", "env.options.rod.substeps=5", "env.options.reward.path=-0.002"])
    env, default = env_config_from_config(cfg), EnvConfig()
    expected = replace(default, rod=replace(default.rod, substeps=5), reward=replace(default.reward, path=-0.002))
    assert env == expected, (env.rod, env.reward)


@pytest.mark.parametrize(
    ("override", "named"),
    [
        ("algo.agent.lstm_hiden_size=64", "algo.agent.lstm_hiden_size"),  # misspelt key
        ("replay.capasity=10", "replay.capasity"),
        ("env.options.rod.substepz=5", "env.options.rod.substepz"),
        ("training.total_steps=many", "training.total_steps=many"),  # wrong type
        ("algo.agent.head_hidden_sizes=[64,wide]", "algo.agent.head_hidden_sizes"),
    ],
)
def test_bad_keys_and_types_are_refused_by_name_when_composing(override, named):
    with pytest.raises(ConfigCompositionException) as info:
        compose_config(["algo=sac", "run_dir=unused", override])
    text = "\n".join(str(e) for e in (info.value, info.value.__cause__) if e is not None)
    assert named in text, f"error {text!r} does not name {named!r}"


def test_a_key_of_another_algorithm_is_refused_by_name():
    # alpha_init is SAC's entropy start; TD-MPC2's agent has no such key
    with pytest.raises(ConfigCompositionException) as info:
        compose_config(["algo=tdmpc2", "algo.agent.alpha_init=0.1", "run_dir=unused"])
    text = f"{info.value}\n{info.value.__cause__}"
    assert "alpha_init" in text and "TdMpc2" in text, text


def test_an_experiment_keeps_its_algorithm_settings_in_experiment_algo():
    # experiment=gpu_sac_a1's SAC settings live in experiment_algo/gpu_sac_a1/sac.yaml, so the
    # experiment composes with either algorithm and only SAC gets them
    sac = compose_config(["algo=sac", "experiment=gpu_sac_a1", "run_dir=unused"])
    assert sac["algo"]["agent"]["alpha_init"] == 0.1 and sac["algo"]["batch_size"] == 128
    tdmpc2 = compose_config(["algo=tdmpc2", "experiment=gpu_sac_a1", "run_dir=unused"])
    assert tdmpc2["task"] == "A1" and "alpha_init" not in tdmpc2["algo"]["agent"]
