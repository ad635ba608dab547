"""The training loop (`algos/training.py`) via `scripts/train.py`: smoke, kill -9 + resume, bad configs."""

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from algos.checkpoint import CheckpointManager, load_checkpoint
from algos.logging import read_csv_log
from algos.registry import make_agent
from algos.replay import make_replay_buffer
from algos.training import (
    Counters,
    RandomPolicy,
    check_same_tasks_and_patients,
    compose_config,
    env_config_from_config,
    restore,
    settings_from_config,
)

REPO = Path(__file__).resolve().parents[2]
TRAIN = [
    sys.executable,
    str(REPO / "scripts" / "train.py"),
    "algo=sac",
    "experiment=smoke",
    "logger.console=false",
]


def run_train(run_dir, *overrides, timeout=420):
    proc = subprocess.run(
        [*TRAIN, f"hydra.run.dir={run_dir}", *overrides],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, f"train.py failed ({proc.returncode}):\n{proc.stderr[-3000:]}"
    return proc


def test_smoke_run_writes_checkpoints_and_logs(tmp_path):
    run_train(tmp_path)
    latest = load_checkpoint(tmp_path / "checkpoints" / "latest.pt")
    assert latest["counters"]["env_steps"] == 400, f"latest at {latest['counters']['env_steps']} steps, expected 400"
    assert latest["counters"]["updates"] == 30, f"{latest['counters']['updates']} updates, expected (400-100)*0.1"
    assert (tmp_path / "checkpoints" / "best.pt").is_file(), "no best.pt"
    rows = read_csv_log(tmp_path / "metrics.csv")
    names = {r["name"] for r in rows}
    for name in (
        "eval/all/success_rate",
        "eval/A3R/path_ratio",
        "eval/all/procedure_time_s",
        "eval/all/peak_tip_force_n",
        "speed/env_steps_per_s",
        "update/loss_qvalue",
    ):
        assert name in names, f"{name} not logged; logged: {sorted(names)}"
    evals = [r["env_steps"] for r in rows if r["name"] == "eval/all/success_rate"]
    assert evals == [200, 400], f"evaluations at {evals}, expected [200, 400]"
    assert list((tmp_path / "tensorboard").glob("events.*")), "no TensorBoard events"


def test_kill_minus_9_then_resume_keeps_counters_replay_and_optimiser(tmp_path):
    overrides = [
        f"hydra.run.dir={tmp_path}",
        "training.total_steps=400",
        "training.checkpoint_every_steps=100",
        "training.eval_every_steps=1000",
        "logger.tensorboard=false",
    ]
    proc = subprocess.Popen([*TRAIN, *overrides], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    latest_path = tmp_path / "checkpoints" / "latest.pt"
    deadline = time.monotonic() + 300
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if latest_path.exists() and load_checkpoint(latest_path)["counters"]["updates"] > 0:
                break
            time.sleep(0.2)
        assert proc.poll() is None, f"training ended before it could be killed:\n{proc.stderr.read()[-2000:]}"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    saved = load_checkpoint(latest_path)  # never torn: written atomically
    steps = saved["counters"]["env_steps"]
    assert 0 < steps < 400 and saved["counters"]["updates"] > 0, f"killed checkpoint counters {saved['counters']}"

    # what a resumed run restores is exactly what the checkpoint holds
    common = ["experiment=smoke", f"run_dir={tmp_path}", *overrides[1:]]
    cfg = compose_config(common)
    settings = settings_from_config(cfg)
    num_envs = cfg["env"]["num_envs"]
    env_config = env_config_from_config(cfg)
    agent = make_agent("sac", cfg["algo"]["agent"], obs_dim=30, action_dim=4, num_tasks=len(env_config.task_names))
    buffer = make_replay_buffer(settings.replay_capacity, num_envs, agent.sequence_length, settings.batch_size)
    payload = CheckpointManager(tmp_path / "checkpoints").load_latest(buffer)
    env_stub = SimpleNamespace(base_env=SimpleNamespace(episode_count=np.zeros(num_envs, dtype=np.int64)))
    counters = Counters()
    restore(payload, agent, env_stub, RandomPolicy(4), counters, "sac", num_envs, env_config)
    assert counters.env_steps == steps and len(buffer) == steps, f"counters {counters}, buffer {len(buffer)}"
    saved_opt = payload["agent_optimizer"]["optimizer"]["state"]
    opt = agent.optimizer_state()["optimizer"]["state"]
    assert saved_opt.keys() == opt.keys() and len(opt) > 0, "optimiser state keys differ"
    for k in opt:
        for name in ("exp_avg", "exp_avg_sq", "step"):
            assert torch.equal(opt[k][name], saved_opt[k][name]), f"optimiser {name} of param {k} not restored"
    assert torch.equal(torch.get_rng_state(), payload["rng"]["torch"]), "torch RNG state not restored"
    assert (env_stub.base_env.episode_count == payload["env_episode_count"]).all(), "episode counters not restored"
    assert (env_stub.base_env.episode_count > 0).all(), "episode counters were never advanced"
    before = buffer[:].select("observation", "action", ("next", "reward")).clone()
    # a resume with other tasks or patients is refused, by name
    for changed, message in (({"tasks": ("A3L",)}, r"trained on tasks \['A3R'\]"), ({"patients": ("P02",)}, "P01")):
        with pytest.raises(ValueError, match=message):
            check_same_tasks_and_patients(payload, replace(env_config, **changed))

    # resume in a fresh process and finish the run
    run_train(tmp_path, "resume=true", *overrides[1:])
    final = load_checkpoint(latest_path)
    assert final["counters"]["env_steps"] == 400, f"resumed run ended at {final['counters']['env_steps']}"
    assert final["counters"]["updates"] == 30, f"{final['counters']['updates']} updates, expected (400-100)*0.1"
    after = make_replay_buffer(settings.replay_capacity, num_envs, agent.sequence_length, settings.batch_size)
    CheckpointManager(tmp_path / "checkpoints").load_latest(after)
    assert len(after) == 400, f"final buffer holds {len(after)} transitions, expected 400"
    rows = before.shape[1]
    kept = after[:][:, :rows].select("observation", "action", ("next", "reward"))
    assert (kept == before).all(), "transitions collected before the checkpoint were lost or changed"
    log = read_csv_log(tmp_path / "metrics.csv")
    resumed = [r["value"] for r in log if r["name"] == "run/resumed_from_env_steps"]
    assert resumed == [steps], f"resume marker {resumed}, expected [{steps}]"
    speed_steps = [r["env_steps"] for r in log if r["name"] == "speed/env_steps_per_s"]
    assert speed_steps == sorted(set(speed_steps)), f"log has repeated steps after resume: {speed_steps}"

    # a wall-clock limit counts the time before the kill too: a resumed run already past it stops
    # after one more batch (4 environments x 25 steps) instead of starting the limit afresh
    spent = final["counters"]["train_seconds"]
    assert spent > saved["counters"]["train_seconds"] > 0, f"loop clock {saved['counters']} -> {final['counters']}"
    run_train(tmp_path, "resume=true", *overrides[2:], "training.total_steps=4000", f"training.time_limit_s={spent}")
    extended = load_checkpoint(latest_path)["counters"]
    assert extended["env_steps"] == 500, f"a run past its time limit went on to {extended['env_steps']} steps"


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("task=A9", "task = 'A9' is invalid: unknown task 'A9'; valid tasks are A1, A2L"),
        ("training.total_steps=0", "total_steps = 0 is invalid; must be an int >= 1"),
        ("replay.storage=disk", "replay_storage = 'disk' is invalid"),
        ("replay.device=gpu", "replay_device = 'gpu' is invalid; must be 'auto', 'cpu', 'cuda' or 'cuda:N'"),
        ("algo.updates_per_step=-1", "updates_per_step = -1 is invalid"),
        ("training.steps_per_collect=1", "steps_per_collect = 1 is invalid; must be an int >= 2"),
        ("+training.eval_evry=5", "unknown training/replay option(s) ['eval_evry']"),
        ("env.options.max_start_target_path_mm=-3", "max_start_target_path_mm = -3 is invalid"),
    ],
)
def test_bad_config_values_are_named(tmp_path, override, message):
    cfg = compose_config(["experiment=smoke", f"run_dir={tmp_path}", override])
    with pytest.raises(ValueError) as info:
        settings_from_config(cfg)
        env_config_from_config(cfg)
    assert message in str(info.value), f"error {str(info.value)!r} does not contain {message!r}"


def test_task_all_is_multi_task_and_a_single_task_uses_all_patients(tmp_path):
    multi = env_config_from_config(compose_config([f"run_dir={tmp_path}", "task=all"]))
    assert multi.tasks == ("A1", "A2L", "A2R", "A3L", "A3R"), multi.tasks
    single = env_config_from_config(compose_config([f"run_dir={tmp_path}", "task=A1"]))
    assert single.tasks == ("A1",) and len(single.patients) == 10, (single.tasks, single.patients)


def test_tdmpc2_smoke_run_through_the_same_loop(tmp_path):
    command = [c if c != "algo=sac" else "algo=tdmpc2" for c in TRAIN]
    proc = subprocess.run(
        [*command, f"hydra.run.dir={tmp_path}"], cwd=REPO, capture_output=True, text=True, timeout=420
    )
    assert proc.returncode == 0, f"train.py algo=tdmpc2 failed ({proc.returncode}):\n{proc.stderr[-3000:]}"
    latest = load_checkpoint(tmp_path / "checkpoints" / "latest.pt")
    assert latest["algo"] == "tdmpc2", latest.get("algo")
    assert latest["counters"]["env_steps"] == 400 and latest["counters"]["updates"] == 30, latest["counters"]
    names = {r["name"] for r in read_csv_log(tmp_path / "metrics.csv")}
    for name in ("eval/all/success_rate", "update/loss_consistency", "update/loss_termination"):
        assert name in names, f"{name} not logged; logged: {sorted(names)}"


def test_command_line_settings_win_over_the_experiments_per_algorithm_ones():
    # experiment=smoke sets algo.agent.lstm_hidden_size=32 for SAC (configs/experiment_algo/smoke/sac.yaml);
    # a command line or sweep value must not be undone by it, and the rest of that file still applies
    base = ["experiment=smoke", "algo=sac", "run_dir=unused"]
    plain, swept = compose_config(base), compose_config([*base, "algo.agent.lstm_hidden_size=48"])
    measured = (plain["algo"]["agent"]["lstm_hidden_size"], swept["algo"]["agent"]["lstm_hidden_size"])
    assert measured == (32, 48), f"LSTM sizes (smoke, smoke + override) {measured}, expected (32, 48)"
    assert swept["algo"]["agent"]["horizon"] == 6, f"smoke's SAC horizon not applied: {swept['algo']['agent']}"
    tdmpc2 = compose_config(["experiment=smoke", "algo=tdmpc2", "run_dir=unused"])["algo"]["agent"]
    assert tdmpc2["model_size"] == "1M" and "lstm_hidden_size" not in tdmpc2, f"SAC's entry reached TD-MPC2: {tdmpc2}"
    inherited = compose_config(["experiment=cpu_study", "algo=tdmpc2", "run_dir=unused"])["algo"]
    assert inherited["batch_size"] == 64 and inherited["agent"]["num_samples"] == 128, (
        f"cpu_study does not carry learn_test's TD-MPC2 settings: {inherited}"
    )
    plain_default = compose_config(["algo=sac", "run_dir=unused"])["algo"]["agent"]
    assert plain_default["lstm_hidden_size"] != 32, "no experiment: no experiment's settings"


def test_retired_algo_overrides_key_is_refused():
    with pytest.raises(ValueError, match="algo_overrides is no longer read"):
        compose_config(["experiment=smoke", "run_dir=unused", "+algo_overrides.sac.batch_size=4"])
