"""The recurrent SAC loss (`algos/sac/loss.py`): embeddings match collection, burn-in, who trains the LSTM."""

import pytest
import torch
from tensordict import TensorDict

from algos.sac.agent import SACAgent, SACConfig
from algos.sac.loss import LEARN_KEY
from algos.sac.networks import NetworkSizes

OBS, ACT, TASKS = 30, 4, 5


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/algos/conftest.py


def make_agent(burn_in=2, horizon=4, encoding="onehot"):
    torch.manual_seed(0)
    sizes = NetworkSizes(lstm_hidden_size=16, head_hidden_sizes=(32, 32), task_encoding=encoding)
    return SACAgent(SACConfig(networks=sizes, burn_in=burn_in, horizon=horizon), OBS, ACT, TASKS)


def rollout(agent, steps, num_envs=3, seed=0):
    """The collection path run step by step on random observations: [E, steps], as the buffer stores it."""
    gen = torch.Generator().manual_seed(seed)
    policy = agent.policy(explore=True)
    h = torch.zeros(num_envs, 1, 16)
    td = TensorDict(
        {
            "observation": torch.randn(num_envs, OBS, generator=gen),
            "task_index": torch.randint(0, TASKS, (num_envs,), generator=gen),
            "is_init": torch.ones(num_envs, 1, dtype=torch.bool),
            "recurrent_state_h": h,
            "recurrent_state_c": h.clone(),
        },
        [num_envs],
    )
    out = []
    with torch.no_grad():
        for _ in range(steps):
            td = policy(td)
            nxt = TensorDict(
                {
                    "observation": torch.randn(num_envs, OBS, generator=gen),
                    "task_index": td["task_index"],
                    "reward": torch.randn(num_envs, 1, generator=gen),
                    "done": torch.zeros(num_envs, 1, dtype=torch.bool),
                    "terminated": torch.zeros(num_envs, 1, dtype=torch.bool),
                    "is_init": torch.zeros(num_envs, 1, dtype=torch.bool),
                    "recurrent_state_h": td["next", "recurrent_state_h"],
                    "recurrent_state_c": td["next", "recurrent_state_c"],
                },
                [num_envs],
            )
            td.set("next", nxt)
            out.append(td.clone())
            td = nxt.select("observation", "task_index", "is_init", "recurrent_state_h", "recurrent_state_c").clone()
    return torch.stack(out, dim=1)


def test_sequence_embeddings_match_collection_path():
    agent = make_agent(burn_in=0)
    data = rollout(agent, 8)
    window = data[:, 3:8]  # starts mid-episode: the stored state must carry the history
    flat = agent.loss.transitions(window).reshape(-1)
    expected = data["embedding"][:, 3:8].reshape(-1, data["embedding"].shape[-1])
    err = (flat["embedding"] - expected).abs().max().item()
    assert err < 1e-5, f"training embeddings differ from collection by {err} (expected < 1e-5)"
    # next-state embedding of the last step: the LSTM applied to its next observation
    with torch.no_grad():
        last_next = agent.embedder.step_module(data[:, 7]["next"].clone().set("is_init", torch.zeros(3, 1, dtype=bool)))
    got = flat["next", "embedding"].reshape(3, 5, -1)[:, -1]
    err = (got - last_next["embedding"]).abs().max().item()
    assert err < 1e-5, f"next embedding of the last step is off by {err} (expected < 1e-5)"


def test_burn_in_steps_get_no_gradient_and_no_loss_unless_episode_start():
    agent = make_agent(burn_in=3, horizon=3)
    data = rollout(agent, 8)[:, 2:]  # rows start mid-episode, from their stored state...
    data["is_init"][0, 0] = True  # ...except row 0, marked as an episode start: its first steps are trained
    obs = data["observation"].clone().requires_grad_(True)
    data.set("observation", obs)
    data = agent.loss.transitions(data)
    trained = int(data[LEARN_KEY].sum())
    assert trained == 6 + 3 + 3, f"{trained} trained transitions, expected 12 (6 + 3 + 3)"
    assert not data[LEARN_KEY][1:, :3].any(), "burn-in steps of rows 1-2 are in the loss mask"
    data["embedding"][data[LEARN_KEY]].sum().backward()
    grad = obs.grad.abs().sum(-1)
    assert (grad[1:, :3] == 0).all(), f"burn-in observations of rows 1-2 got gradient {grad[1:, :3]}"
    assert (grad[0, :3] > 0).all(), f"episode-start row lost gradient on its first steps: {grad[0, :3]}"
    assert (grad[:, 3:] > 0).all(), f"trained steps without gradient: {grad[:, 3:]}"


def test_lstm_is_trained_by_the_critic_only_and_actor_by_its_loss():
    agent = make_agent()
    data = rollout(agent, agent.sequence_length)
    losses = agent.loss(data)
    lstm_params = list(agent.embedder.parameters())
    actor_params = list(agent.actor.parameters())
    g_actor = torch.autograd.grad(
        losses["loss_actor"], lstm_params + actor_params, allow_unused=True, retain_graph=True
    )
    lstm_from_actor = sum(0.0 if g is None else g.abs().sum().item() for g in g_actor[: len(lstm_params)])
    actor_from_actor = sum(0.0 if g is None else g.abs().sum().item() for g in g_actor[len(lstm_params) :])
    assert lstm_from_actor == 0.0, f"actor loss reached the LSTM (|grad| = {lstm_from_actor}, expected 0)"
    assert actor_from_actor > 0.0, "actor loss gave the actor no gradient"
    g_q = torch.autograd.grad(losses["loss_qvalue"], lstm_params, allow_unused=True)
    lstm_from_q = sum(0.0 if g is None else g.abs().sum().item() for g in g_q)
    assert lstm_from_q > 0.0, "critic loss gave the LSTM no gradient"


def test_update_moves_weights_and_soft_updates_targets():
    agent = make_agent(encoding="embedding")
    data = rollout(agent, agent.sequence_length)
    sac = agent.loss.sac
    online0 = sac.qvalue_network_params.clone().detach()
    target0 = sac.target_qvalue_network_params.clone().detach()
    actor0 = [p.detach().clone() for p in agent.actor.parameters()]
    scalars = agent.update(data)
    for key in ("loss_qvalue", "loss_actor", "loss_alpha", "alpha", "entropy"):
        assert key in scalars and torch.isfinite(torch.as_tensor(scalars[key])), (
            f"{key} missing or not finite: {scalars}"
        )
    moved = any((p - q).abs().max() > 0 for p, q in zip(agent.actor.parameters(), actor0, strict=True))
    assert moved, "the collection policy's actor did not change after an update (weights not shared?)"
    online1, target1 = sac.qvalue_network_params.detach(), sac.target_qvalue_network_params.detach()
    tau = agent.config.tau
    for key in online0.keys(True, True):
        expected = (1 - tau) * target0[key] + tau * online1[key]
        err = (target1[key] - expected).abs().max().item()
        assert err < 1e-6, f"target {key} off the soft update by {err} (tau = {tau})"
    assert agent.optimizer_state()["num_updates"] == 1


def test_policy_modes_and_config_errors():
    agent = make_agent()
    data = rollout(agent, 1)[:, 0]
    td = data.select("observation", "task_index", "is_init", "recurrent_state_h", "recurrent_state_c")
    with torch.no_grad():
        a1 = agent.policy(explore=False)(td.clone())["action"]
        a2 = agent.policy(explore=False)(td.clone())["action"]
        s1 = agent.policy(explore=True)(td.clone())["action"]
    assert torch.equal(a1, a2), "deterministic policy gave two different actions"
    assert not torch.equal(a1, s1), "exploring policy returned the deterministic action"
    assert a1.abs().max() <= 1.0 and s1.abs().max() <= 1.0, "actions left [-1, 1]"
    for bad, word in (
        ({"gamma": 1.5}, "gamma"),
        ({"lstm_hidden_size": 0}, "lstm_hidden_size"),
        ({"task_encoding": "bits"}, "task_encoding"),
        ({"lr": 1e-3}, "unknown"),
    ):
        try:
            SACConfig.from_dict(bad)
        except ValueError as err:
            assert word in str(err), f"error for {bad} does not name {word!r}: {err}"
        else:
            raise AssertionError(f"SACConfig accepted {bad}")


def test_actor_and_critic_learn_a_one_step_bandit():
    """Reward = first action component, every step terminal: the mean action must move towards +1."""
    torch.manual_seed(0)
    sizes = NetworkSizes(lstm_hidden_size=16, head_hidden_sizes=(32, 32))
    config = SACConfig(networks=sizes, burn_in=0, horizon=2, actor_lr=3e-3, critic_lr=3e-3, alpha_init=0.01)
    agent = SACAgent(config, OBS, ACT, TASKS)
    gen = torch.Generator().manual_seed(1)
    rows, steps = 32, 2
    for _ in range(300):
        action = torch.rand(rows, steps, ACT, generator=gen) * 2 - 1
        ones = torch.ones(rows, steps, 1, dtype=torch.bool)
        obs = torch.randn(rows, steps, OBS, generator=gen)
        batch = TensorDict(
            {
                "observation": obs,
                "task_index": torch.zeros(rows, steps, dtype=torch.long),
                "is_init": ones,
                "action": action,
                "next": {
                    "observation": torch.randn(rows, steps, OBS, generator=gen),
                    "reward": action[..., :1],
                    "done": ones,
                    "terminated": ones,
                },
            },
            [rows, steps],
        )
        agent.update(batch)
    td = TensorDict(
        {
            "observation": torch.randn(64, OBS, generator=gen),
            "task_index": torch.zeros(64, dtype=torch.long),
            "is_init": torch.ones(64, 1, dtype=torch.bool),
        },
        [64],
    )
    with torch.no_grad():
        mean_action = agent.policy(explore=False)(td)["action"].mean(0)
    assert mean_action[0] > 0.5, f"mean of the rewarded action component {mean_action[0]:.3f}, expected > 0.5"
