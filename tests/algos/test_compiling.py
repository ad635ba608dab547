"""Compiled updates and acting (`algos/compiling.py`) compute what the eager code computes.

Each test builds an eager agent and a compiled twin from the same state (weights, optimiser
moments, step counters: the resume path), then runs the same seeded update or acting step on both.
The compiled functions are captured whole (`fullgraph=True`: a graph break fails the test) and a
second call must not recompile. The default backend, "aot_eager", checks capture and AOTAutograd's
forward/backward split in seconds; inductor's generated kernels take minutes to build on a 2-core
CPU, so their variant runs only with THROMBONAV_INDUCTOR_TESTS=1 (random ops then fall back to
eager's RNG so that both sides draw the same numbers).
"""

import contextlib
import io
import os
import shutil

import pytest
import torch
import torch._dynamo
import torch._inductor.config
from tensordict import TensorDict

from algos.compiling import CompileOptions
from algos.sac.agent import SACAgent, SACConfig
from algos.sac.networks import NetworkSizes
from algos.tdmpc2.agent import TdMpc2Agent
from algos.tdmpc2.config import TdMpc2Config
from tests.algos.sac.test_loss import rollout
from tests.algos.test_tdmpc2_loss import tiny_config, toy_batch

OBS, ACT, TASKS = 30, 4, 5
RUN_INDUCTOR = os.environ.get("THROMBONAV_INDUCTOR_TESTS") == "1"
HAVE_CXX = any(shutil.which(c) for c in (os.environ.get("CXX", "g++"), "c++", "clang++"))
BACKENDS = [
    "aot_eager",
    pytest.param(
        "inductor",
        marks=pytest.mark.skipif(
            not (RUN_INDUCTOR and HAVE_CXX),
            reason="inductor builds these graphs in ~4 min on a 2-core CPU (set THROMBONAV_INDUCTOR_TESTS=1)"
            if HAVE_CXX
            else "no C++ compiler for inductor on this machine",
        ),
    ),
]


@pytest.fixture(autouse=True)
def fresh_dynamo():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch._dynamo.reset()
    yield
    torch._dynamo.reset()
    torch.set_num_threads(threads)


@contextlib.contextmanager
def same_random_numbers(backend):
    with torch._inductor.config.patch(fallback_random=backend == "inductor"):
        yield


def assert_close(name, got, expected, tol=1e-5):
    err = (got.float() - expected.float()).abs().max().item()
    scale = max(expected.float().abs().max().item(), 1.0)
    assert err <= tol * scale, f"{name}: compiled vs eager differ by {err:.3g} (tolerance {tol * scale:.3g})"


def assert_same_step(eager, compiled, lr):
    """Same gradients and the same parameters after the optimiser step (float rounding aside)."""
    for (name, p), q in zip(eager.named_parameters(), compiled.parameters(), strict=True):
        if p.grad is not None or q.grad is not None:
            assert p.grad is not None and q.grad is not None, f"{name}: a gradient is missing on one side"
            assert_close(f"gradient of {name}", q.grad, p.grad, tol=1e-4)
    for (name, a), b in zip(eager.state_dict().items(), compiled.state_dict().values(), strict=True):
        err = (a.float() - b.float()).abs().max().item()
        assert err <= 0.01 * lr, (
            f"after the update, {name}: compiled vs eager differ by {err:.3g} (tolerance {0.01 * lr})"
        )


def twins(make):
    """An eager agent and its compiled twin, built alike."""
    eager, compiled = make(False), make(True)
    assert list(eager.state_dict()) == list(compiled.state_dict()), "compiling changed the state_dict keys"
    return eager, compiled


def restore_from(target, source):
    """What resuming does: the source's state through a checkpoint file (no tensors shared)."""
    buffer = io.BytesIO()
    torch.save({"agent": source.state_dict(), "optimizer": source.optimizer_state()}, buffer)
    buffer.seek(0)
    saved = torch.load(buffer, weights_only=False)
    target.load_state_dict(saved["agent"])
    target.load_optimizer_state(saved["optimizer"])


def run_twice_without_recompiling(fn):
    """fn() once (compiles), then again with recompilation an error."""
    first = fn()
    with torch._dynamo.config.patch(error_on_recompile=True):
        fn()
    return first


def check_update(eager, compiled, batch, backend, lr):
    """After one eager update, the compiled twin resumed from it makes the same next update."""
    eager.update(batch)
    restore_from(compiled, eager)

    def update(agent):
        torch.manual_seed(1)
        return agent.update(batch)

    with same_random_numbers(backend):
        run_twice_without_recompiling(lambda: update(compiled))
        restore_from(compiled, eager)  # undo the two compiled updates
        got = update(compiled)
    expected = update(eager)
    assert set(got) == set(expected), f"update scalars differ: {sorted(set(got) ^ set(expected))}"
    for key in expected:
        assert_close(key, got[key], expected[key])
    assert_same_step(eager, compiled, lr)


@pytest.mark.parametrize("backend", BACKENDS)
def test_compiled_tdmpc2_update_and_planner_match_eager(backend):
    torch.manual_seed(0)
    eager, compiled = twins(
        lambda on: TdMpc2Agent(
            tiny_config(burn_in=1, max_plan_envs=2, compile=on, compile_backend=backend), OBS, ACT, TASKS
        )
    )
    check_update(eager, compiled, toy_batch(eager.cfg, num=16), backend, eager.cfg.lr)
    assert compiled.update_count == eager.update_count == 2

    num_envs = 3  # planned in groups of 2 and 1 (max_plan_envs = 2)
    inputs = (
        torch.randn(num_envs, OBS),
        torch.tensor([0, 2, 4]),
        torch.tensor([True, False, False]),
        (torch.randn(num_envs, eager.cfg.lstm_dim), torch.randn(num_envs, eager.cfg.lstm_dim)),
        torch.rand(num_envs, eager.cfg.horizon, ACT) * 2 - 1,
    )

    def act(agent):
        torch.manual_seed(2)
        action, (hidden, cell), mean = agent.act(*inputs, explore=True)
        return {"action": action, "hidden": hidden, "cell": cell, "plan_mean": mean}

    with same_random_numbers(backend):
        got = run_twice_without_recompiling(lambda: act(compiled))
    expected = act(eager)
    for key in expected:
        assert_close(f"act {key}", got[key], expected[key])


@pytest.mark.parametrize("backend", BACKENDS)
def test_compiled_sac_update_matches_eager(backend):
    sizes = NetworkSizes(lstm_hidden_size=16, head_hidden_sizes=(32, 32))

    def make(on):
        torch.manual_seed(0)
        config = SACConfig(
            networks=sizes, burn_in=2, horizon=4, max_grad_norm=10.0, compile=on, compile_backend=backend
        )
        return SACAgent(config, OBS, ACT, TASKS)

    eager, compiled = twins(make)
    data = rollout(eager, eager.sequence_length, num_envs=4)
    data["is_init"][0, 0] = True  # one row starts an episode: its burn-in is trained too
    config = eager.config
    check_update(eager, compiled, data, backend, max(config.actor_lr, config.critic_lr, config.alpha_lr))


def test_unrolled_lstm_matches_nn_lstm():
    """The cell-by-cell LSTM that compiled SAC updates run equals nn.LSTM (two layers, with burn-in)."""
    torch.manual_seed(0)
    sizes = NetworkSizes(lstm_hidden_size=8, lstm_num_layers=2)
    embedder = SACAgent(SACConfig(networks=sizes), OBS, ACT, TASKS).embedder
    obs, task = torch.randn(3, 6, OBS), torch.randint(0, TASKS, (3, 6))
    hidden = (torch.randn(2, 3, 8), torch.randn(2, 3, 8))
    starts = torch.tensor([True, False, False])
    expected = embedder.sequence(obs, task, hidden, 2, starts)
    embedder.unrolled = True
    assert_close("unrolled LSTM embedding", embedder.sequence(obs, task, hidden, 2, starts), expected, tol=1e-6)


def test_update_scalars_stay_on_the_device():
    """The update returns tensors (no .item() per update); the loop fetches them when it logs."""
    agent = TdMpc2Agent(tiny_config(), OBS, ACT, TASKS)
    out = agent.update(toy_batch(agent.cfg, num=8))
    kinds = {key: type(value).__name__ for key, value in out.items() if not isinstance(value, torch.Tensor)}
    assert not kinds, f"update returned host values {kinds}, expected 0-d tensors"
    assert all(value.dim() == 0 and not value.requires_grad for value in out.values())
    assert isinstance(TensorDict(out, []), TensorDict)


def test_compile_options_are_validated():
    for bad, word in (
        ({"mode": "fastest"}, "compile_mode"),
        ({"backend": "xla"}, "compile_backend"),
        ({"backend": "aot_eager", "mode": "reduce-overhead"}, "compile_mode"),
        ({"enabled": "yes"}, "compile"),
    ):
        with pytest.raises(ValueError, match=word):
            CompileOptions(**bad)
    with pytest.raises(ValueError, match="compile_mode"):
        TdMpc2Config(compile_mode="turbo")
    with pytest.raises(ValueError, match="compile_backend"):
        SACConfig.from_dict({"compile_backend": "tvm2"})
    assert CompileOptions(True, "reduce-overhead").cudagraphs and not CompileOptions(True).cudagraphs
