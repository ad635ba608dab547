"""TD-MPC2's loss and world model (`algos/tdmpc2/loss.py`, `world_model.py`): tasks, masks, termination."""

import pytest
import torch
from tensordict import TensorDict

from algos.tdmpc2.agent import TdMpc2Agent
from algos.tdmpc2.math import two_hot_inv
from algos.tdmpc2.world_model import WorldModel
from tests.algos.tdmpc2_configs import small_tdmpc2

OBS, ACT, TASKS = 30, 4, 5


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/algos/conftest.py


def tiny_config(**kw):
    return small_tdmpc2(width=32, iterations=2, **kw)


def toy_batch(cfg, num=32, seed=0):
    """Sub-trajectories of a deterministic toy system: obs drifts by the action, reward = -|obs[0]|."""
    gen = torch.Generator().manual_seed(seed)
    rows = cfg.sequence_length
    obs = torch.zeros(num, rows + 1, OBS)
    obs[:, 0] = torch.randn(num, OBS, generator=gen) * 0.5
    action = torch.rand(num, rows, ACT, generator=gen) * 2 - 1
    for t in range(rows):
        obs[:, t + 1] = obs[:, t]
        obs[:, t + 1, :ACT] += 0.3 * action[:, t]
    reward = -obs[:, 1:, :1].abs()
    terminated = obs[:, 1:, :1].abs() < 0.05
    return TensorDict(
        {
            "observation": obs[:, :-1],
            "action": action,
            "task_index": torch.randint(0, TASKS, (num, rows), generator=gen),
            "is_init": torch.zeros(num, rows, 1, dtype=torch.bool),
            "next": {
                "observation": obs[:, 1:],
                "reward": reward,
                "terminated": terminated,
                "done": terminated.clone(),
            },
        },
        [num, rows],
    )


def test_multi_task_forward_shapes_and_task_embedding_norm():
    cfg = tiny_config()
    model = WorldModel(cfg, OBS, ACT, TASKS)
    task = torch.arange(TASKS)
    task_vec = model.task_vector(task)
    assert task_vec.shape == (TASKS, 8) and (task_vec.norm(dim=-1) <= 1 + 1e-5).all(), f"norms {task_vec.norm(dim=-1)}"
    state = model.embed_step(torch.randn(TASKS, OBS), model.initial_state(TASKS))
    z = model.encode(state[0], task_vec)
    action = model.pi(z, task_vec, model.action_mask(task))[0]
    assert z.shape == (TASKS, 16) and action.shape == (TASKS, ACT) and action.abs().max() <= 1
    assert model.next(z, action, task_vec).shape == z.shape
    assert model.q_logits(z, action, task_vec).shape == (cfg.num_q, TASKS, cfg.num_bins)
    assert model.q_value(z, action, task_vec, "min").shape == (TASKS, 1)
    assert model.predict_termination(z, task_vec).shape == (TASKS, 1)
    # zero-initialised reward and Q output layers decode to 0
    assert model.predict_reward(z, action, task_vec).abs().max() < 1e-6
    # a different task changes the prediction (the embedding reaches the heads)
    other = model.task_vector((task + 1) % TASKS)
    assert not torch.allclose(model.next(z, action, task_vec), model.next(z, action, other))


def test_q_value_of_two_sampled_heads_equals_the_full_ensemble_read():
    """Without dropout q_value runs only its two random heads: the same values as all heads, then two."""
    model = WorldModel(tiny_config(num_q=5), OBS, ACT, TASKS).eval()
    with torch.no_grad():
        for p in (*model.q_ensemble.parameters(), *model.target_q_ensemble.parameters()):
            p.normal_(std=0.3)  # the output layers start at zero
    z, action = torch.randn(7, model.cfg.latent_dim), torch.rand(7, ACT) * 2 - 1
    task_vec = model.task_vector(torch.arange(7) % TASKS)
    cfg = model.cfg
    for source in ("online", "target", "detached"):
        for reduction in ("min", "avg"):
            torch.manual_seed(3)
            got = model.q_value(z, action, task_vec, reduction, source)
            torch.manual_seed(3)
            pair = torch.randperm(cfg.num_q)[:2]
            values = two_hot_inv(model.q_logits(z, action, task_vec, source)[pair], cfg.vmin, cfg.vmax, cfg.num_bins)
            expected = values.min(0).values if reduction == "min" else values.mean(0)
            err = (got - expected).abs().max().item()
            assert err < 1e-6, f"{source}/{reduction}: two-head value differs from the full read by {err}"


def test_action_mask_zeroes_dims_and_scales_entropy():
    masks = [[1, 1, 1, 1], [1, 0, 1, 0], [1, 1, 1, 1], [1, 1, 1, 1], [0, 0, 1, 0]]
    model = WorldModel(tiny_config(action_masks=masks), OBS, ACT, TASKS)
    z = torch.rand(3000, 16)
    task = torch.tensor([0, 1, 4]).repeat(1000)
    action, mean, log_prob, scaled_entropy = model.pi(z, model.task_vector(task), model.action_mask(task))
    mask = torch.tensor(masks, dtype=torch.float32)[task]
    assert (action[mask == 0] == 0).all() and (mean[mask == 0] == 0).all(), "masked action dims are not zero"
    ratio = (scaled_entropy / -log_prob).squeeze(-1)
    expected = mask.sum(-1)
    assert torch.allclose(ratio, expected, rtol=1e-4), f"entropy scale {ratio[:3]}, expected {expected[:3]}"


ALL_SWITCHES = {"balance_terminals": True, "ground_heads": True, "spread_episode_ends": True}


@pytest.mark.parametrize("switches", [{}, ALL_SWITCHES], ids=["default", "all"])
def test_termination_enters_td_target_and_head_learns_it(switches):
    """Also with the A/B switches of BENCHMARKS.md's "Where the success signal was lost" on."""
    cfg = tiny_config(burn_in=0, horizon=1, **switches)
    agent = TdMpc2Agent(cfg, OBS, ACT, TASKS)
    batch = toy_batch(cfg, num=64)
    terminated = torch.zeros(64, 1, 1, dtype=torch.bool)
    terminated[:32] = True
    batch["next", "terminated"], batch["next", "done"] = terminated, terminated.clone()
    batch["next", "reward"] = torch.full((64, 1, 1), 0.5)
    # make the target Q large so that bootstrapping is visible: decoded ~ symexp(10) ~ 2.2e4
    with torch.no_grad():
        agent.model.target_q_ensemble[-1].bias[:, -1] = 50.0
    out = agent.loss_module(batch)
    td = out["td_target_mean"].item()
    expected_min = 0.5 + 0.5 * cfg.resolved_discount * 2.0e4  # half the samples bootstrap
    assert td > expected_min, f"mean TD target {td:.1f}: the non-terminal half must bootstrap (> {expected_min:.1f})"
    # the termination head, applied to the predicted next latent, separates terminal from non-terminal
    batch["observation"][:32, :, 0] += 3.0
    batch["next", "observation"][:32, :, 0] += 3.0
    for _ in range(150):
        agent.update(batch)
    model = agent.model.eval()
    with torch.no_grad():
        emb = model.embed_step(batch["observation"][:, 0], model.initial_state(64))[0]
        task_vec = model.task_vector(batch["task_index"][:, 0])
        next_z = model.next(model.encode(emb, task_vec), batch["action"][:, 0], task_vec)
        prob = model.predict_termination(next_z, task_vec).squeeze(-1)
    assert prob[:32].min() > 0.5 > prob[32:].max(), (
        f"termination probs: terminal min {prob[:32].min():.3f}, non-terminal max {prob[32:].max():.3f}"
    )


def test_loss_decreases_on_fixed_dataset():
    torch.manual_seed(0)
    cfg = tiny_config()
    agent = TdMpc2Agent(cfg, OBS, ACT, TASKS)
    batch = toy_batch(cfg, num=64)
    first = agent.update(batch)
    for _ in range(200):
        last = agent.update(batch)
    for key, factor in (("consistency", 0.5), ("reward_ce", 0.7), ("value_ce", 0.7), ("loss_model", 0.5)):
        assert last[key] < factor * first[key], f"{key}: {first[key]:.4f} -> {last[key]:.4f}, expected < x{factor}"


def test_window_masks_after_done_and_padding_and_short_episodes():
    cfg = tiny_config(burn_in=2, horizon=3)
    agent = TdMpc2Agent(cfg, OBS, ACT, TASKS)
    batch = toy_batch(cfg, num=3)
    batch["next", "done"][:] = False
    batch["next", "done"][0, 3] = True  # sample 0: episode ends at window step 1
    batch.set(("collector", "mask"), torch.ones(3, 5, dtype=torch.bool))
    batch["collector", "mask"][1, 4] = False  # sample 1: one padded row -> window shifts one row earlier
    batch["collector", "mask"][2, 2:] = False  # sample 2: a 2-row episode -> window rows 0, 1
    rows, _, _, valid = agent.loss_module._window(batch)
    assert rows.tolist() == [[2, 3, 4], [1, 2, 3], [0, 1, 2]], f"window rows {rows.tolist()}"
    assert valid.tolist() == [[1, 1, 0], [1, 1, 1], [1, 1, 0]], f"valid transitions {valid.tolist()}"


@pytest.mark.parametrize("spread", [False, True])
def test_episode_ends_land_at_every_window_position_when_spread(spread):
    """A slice that ends its episode puts that end at the window's last position, or (spread) at any."""
    cfg = tiny_config(burn_in=2, horizon=3, spread_episode_ends=spread)
    agent = TdMpc2Agent(cfg, OBS, ACT, TASKS)
    batch = toy_batch(cfg, num=600)
    batch["next", "done"][:] = False
    batch.set(("collector", "mask"), torch.ones(600, 5, dtype=torch.bool))
    batch["collector", "mask"][:300, 4] = False  # samples 0-299: a 4-row slice ending its episode
    batch["next", "done"][:300, 3] = True
    torch.manual_seed(0)
    rows, _, _, valid = agent.loss_module._window(batch)
    position = (rows[:300] == 3).float().argmax(1)  # where the episode's end sits in the window
    counts = torch.bincount(position, minlength=3).tolist()
    if spread:
        assert min(counts) >= 70, f"episode ends per window position {counts}, expected ~100 each"
    else:
        assert counts == [0, 0, 300], f"episode ends per window position {counts}, expected all last"
    ends = valid[:300].gather(1, position[:, None])
    assert bool((ends == 1).all()), "an episode's end fell out of the valid transitions"
    assert bool((valid[:300].sum(1) == position + 1).all()), "transitions after the episode's end are valid"
    assert rows[300:].tolist() == [[2, 3, 4]] * 300, "slices that do not end an episode moved"
