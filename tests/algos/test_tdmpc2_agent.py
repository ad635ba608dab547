"""The TD-MPC2 agent (`algos/tdmpc2/agent.py`): checkpoints, acting in the real environment, and learning."""

import pytest
import torch
from torchrl.envs import InitTracker, TransformedEnv

from algos.evaluation import RandomPolicy
from algos.replay import make_replay_buffer, sample_sequences, transitions_for_replay
from algos.tdmpc2.agent import TdMpc2Agent
from envs.config import EnvConfig
from envs.thrombonav_env import ACTION_DIM, NUM_TASKS, OBS_DIM, ThromboNavEnv
from tests.algos.tdmpc2_configs import small_tdmpc2

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/algos/conftest.py


def small_config(**kw):
    return small_tdmpc2(width=64, iterations=3, **{"episode_length": 30, **kw})


def make_env(agent, num_envs, task="A1", max_steps=30, seed=0):
    config = EnvConfig(patients=("P01",), tasks=(task,), max_steps=max_steps)
    env = TransformedEnv(ThromboNavEnv(batch_size=[num_envs], config=config, seed=seed), InitTracker())
    env.append_transform(agent.make_primer())
    return env


def test_checkpoint_round_trip(tmp_path):
    from tests.algos.test_tdmpc2_loss import toy_batch

    cfg = small_config()
    agent = TdMpc2Agent(cfg, OBS_DIM, ACTION_DIM, NUM_TASKS)
    batch = toy_batch(cfg, num=16)
    for _ in range(3):
        agent.update(batch)
    path = tmp_path / "ckpt.pt"
    torch.save({"model": agent.state_dict(), "optim": agent.optimizer_state()}, path)
    restored = TdMpc2Agent(cfg, OBS_DIM, ACTION_DIM, NUM_TASKS)
    ckpt = torch.load(path, weights_only=False)
    restored.load_state_dict(ckpt["model"])
    restored.load_optimizer_state(ckpt["optim"])
    for (name, a), b in zip(agent.state_dict().items(), restored.state_dict().values(), strict=True):
        assert torch.equal(a, b), f"{name} differs after the round trip"
    assert restored.update_count == 3 and restored.loss_module.scale.value == agent.loss_module.scale.value
    # identical continuation: same seed -> same next update
    torch.manual_seed(7)
    expected = agent.update(batch)
    torch.manual_seed(7)
    got = restored.update(batch)
    for key in ("loss_model", "loss_pi", "grad_norm"):
        assert float(got[key]) == pytest.approx(float(expected[key]), rel=1e-6), (
            f"{key}: restored {got[key]} vs {expected[key]}"
        )


def test_acts_in_the_environment_with_recurrent_state():
    agent = TdMpc2Agent(small_config(), OBS_DIM, ACTION_DIM, NUM_TASKS)
    env = make_env(agent, num_envs=3)
    rollout = env.rollout(4, agent.policy(explore=True), break_when_any_done=False)
    assert rollout.shape == (3, 4)
    assert rollout["action"].abs().max() <= 1
    hidden = rollout["tdmpc2_lstm_hidden"]
    assert (hidden[:, 0] == 0).all(), "the primer must start every episode from a zero LSTM state"
    assert (hidden[:, 1:].abs().sum(-1) > 0).all(), "the LSTM state must be carried between steps"
    assert (rollout["tdmpc2_plan_mean"][:, 1:].abs().sum((-1, -2)) > 0).all(), "planner mean not carried"


def test_planning_off_acts_with_the_policy_prior():
    """mpc=false (planning off, for speed): the prior's mean when evaluating, a sample when exploring."""
    torch.manual_seed(0)
    agent = TdMpc2Agent(small_config(mpc=False), OBS_DIM, ACTION_DIM, NUM_TASKS)
    agent.planner.forward = lambda *args, **kw: pytest.fail("the planner ran with mpc=false")
    num_envs = 4
    obs, task = torch.randn(num_envs, OBS_DIM), torch.arange(num_envs) % NUM_TASKS
    is_init = torch.ones(num_envs, dtype=torch.bool)
    state = agent.model.initial_state(num_envs)
    plan_mean = torch.zeros(num_envs, agent.cfg.horizon, ACTION_DIM)
    action, _, mean_out = agent.act(obs, task, is_init, state, plan_mean, explore=False)
    with torch.no_grad():
        model = agent.model.eval()
        hidden, _ = model.embed_step(obs, state, is_init)
        z = model.encode(hidden, model.task_vector(task))
        expected = model.pi(z, model.task_vector(task), model.action_mask(task))[1]
    err = (action - expected).abs().max().item()
    assert err < 1e-6, f"evaluation action differs from the prior's mean by {err}"
    assert torch.equal(mean_out, plan_mean), "the plan mean changed without planning"
    explored = agent.act(obs, task, is_init, state, plan_mean, explore=True)[0]
    assert (explored - expected).abs().max() > 1e-3, "exploring returned the deterministic action"


def mean_reward(env, policy, steps, seed):
    env.set_seed(seed)
    rollout = env.rollout(steps, policy, break_when_any_done=False)
    return rollout["next", "reward"].mean().item()


def test_learns_to_beat_random_actions_on_a1():
    """A few hundred steps of A1 (common iliac -> descending aorta) are enough to learn to advance."""
    torch.manual_seed(0)
    num_envs, seed_steps, train_steps = 8, 20, 40
    agent = TdMpc2Agent(small_config(), OBS_DIM, ACTION_DIM, NUM_TASKS)
    env = make_env(agent, num_envs)
    buffer = make_replay_buffer(4096, num_envs, agent.sequence_length, batch_size=64)
    extra = list(agent.recurrent_keys)
    td = env.reset()
    for step in range(seed_steps + train_steps):
        if step < seed_steps:
            td["action"] = torch.rand(num_envs, ACTION_DIM) * 2 - 1
            for key in extra:
                td[("next", key)] = td[key]
        else:
            td = agent.policy(explore=True)(td)
        td, td_next = env.step_and_maybe_reset(td)
        buffer.extend(transitions_for_replay(td.unsqueeze(0), extra_keys=extra))  # one time row of E columns
        if step >= seed_steps - 1:
            for _ in range(seed_steps if step == seed_steps - 1 else 2):
                agent.update(sample_sequences(buffer, agent.sequence_length))
        td = td_next
    eval_env = make_env(agent, num_envs, seed=123)
    learned = mean_reward(eval_env, agent.policy(explore=False), 30, seed=123)
    random = mean_reward(eval_env, RandomPolicy(ACTION_DIM, seed=0), 30, seed=123)
    assert learned > random + 0.002, f"mean reward per step: TD-MPC2 {learned:.5f}, random {random:.5f}"
