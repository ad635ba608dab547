"""Sequence replay and trajectory datasets (`algos/replay.py`)."""

import json

import pytest
import torch
from tensordict import TensorDict

from algos.replay import (
    AUTO_GPU_SHARE,
    SEGMENT_END_KEY,
    DatasetError,
    add_trajectories,
    choose_replay_device,
    load_trajectory_dataset,
    make_replay_buffer,
    mark_column_ends,
    replay_bytes_per_transition,
    sample_sequences,
    save_trajectory_dataset,
    transitions_for_replay,
)

E, OBS = 3, 30


def collector_batch(start, steps, episode_length=7):
    """[E, steps] like a collector: "observation" holds step t, episodes end every `episode_length`."""
    t = torch.arange(start, start + steps, dtype=torch.float32).expand(E, steps).clone()
    t = t + 1000 * torch.arange(E)[:, None]  # env id in the thousands
    local = torch.arange(start, start + steps).expand(E, steps)
    done = (local % episode_length == episode_length - 1)[..., None]
    is_init = (local % episode_length == 0)[..., None]
    nxt = TensorDict(
        {
            "observation": (t + 1)[..., None].expand(E, steps, OBS).clone(),
            "reward": torch.zeros(E, steps, 1),
            "done": done,
            "terminated": done.clone(),
            "truncated": torch.zeros_like(done),
        },
        [E, steps],
    )
    return TensorDict(
        {
            "observation": t[..., None].expand(E, steps, OBS).clone(),
            "task_index": torch.zeros(E, steps, dtype=torch.long),
            "is_init": is_init,
            "action": torch.zeros(E, steps, 4),
            "next": nxt,
            "extra": torch.zeros(E, steps),
        },
        [E, steps],
    )


def check_slices(sample, ends_every=7):
    """Every row is one env's consecutive steps, and no episode end occurs before a row's last real step."""
    t = sample["observation"][..., 0]
    mask = sample["collector", "mask"]
    for row in range(t.shape[0]):
        real = t[row][mask[row]]
        assert (real.diff() == 1).all(), f"row {row} is not consecutive: {real.tolist()}"
        assert len(set((real // 1000).tolist())) == 1, f"row {row} mixes environments: {real.tolist()}"
        done = sample["next", "done"][row][mask[row]].reshape(-1)
        assert not done[:-1].any(), f"row {row} crosses an episode end: t = {real.tolist()}, done = {done.tolist()}"


def test_slices_stay_in_one_episode_and_come_as_batch_time():
    buffer = make_replay_buffer(capacity=60, num_envs=E, sequence_length=4, batch_size=64)
    for k in range(8):  # wraps the 20-row ring more than once
        buffer.extend(transitions_for_replay(collector_batch(5 * k, 5)))
    assert len(buffer) == 60, f"buffer holds {len(buffer)}, expected its capacity 60"
    sample = sample_sequences(buffer, 4)
    assert sample.shape == (64, 4), f"sample shape {tuple(sample.shape)}, expected (64, 4)"
    assert "extra" not in sample.keys(), "environment extras should not be stored"
    check_slices(sample)


def test_short_episodes_are_padded_and_masked():
    buffer = make_replay_buffer(capacity=60, num_envs=E, sequence_length=6, batch_size=32)
    buffer.extend(transitions_for_replay(collector_batch(0, 12, episode_length=3)))
    sample = sample_sequences(buffer, 6)
    real = sample["collector", "mask"].sum(1)
    assert (real == 3).all(), f"real steps per row {real.tolist()}, expected 3 (episodes of 3)"
    check_slices(sample)


def test_marked_column_ends_split_slices_and_survive_dump_load(tmp_path):
    buffer = make_replay_buffer(capacity=90, num_envs=E, sequence_length=4, batch_size=256)
    buffer.extend(transitions_for_replay(collector_batch(0, 5, episode_length=100)))
    buffer.dumps(tmp_path / "rb")
    restored = make_replay_buffer(capacity=90, num_envs=E, sequence_length=4, batch_size=256)
    restored.loads(tmp_path / "rb")
    assert len(restored) == len(buffer) == 15, f"restored {len(restored)} of {len(buffer)} transitions"
    same = torch.equal(restored[:]["observation"], buffer[:]["observation"])
    assert same, "restored observations differ"
    mark_column_ends(restored)  # as after a resume: the old episodes stop at step 4
    restored.extend(transitions_for_replay(collector_batch(5, 5, episode_length=100)))
    sample = sample_sequences(restored, 4)
    t = sample["observation"][..., 0] % 1000
    crossing = ((t[:, :-1] == 4) & (t[:, 1:] == 5) & sample["collector", "mask"][:, 1:]).any()
    assert not crossing, "a slice joined the pre-resume episode to the post-resume one"


def test_dataset_round_trip_into_a_buffer(tmp_path):
    flat = collector_batch(0, 14)[0].select(
        *transitions_for_replay(collector_batch(0, 1)).keys(True, True), strict=False
    )
    save_trajectory_dataset(tmp_path / "ds", flat, OBS, 4, 5, {"made_by": "test"})
    data, meta = load_trajectory_dataset(
        tmp_path / "ds", expected_obs_dim=OBS, expected_action_dim=4, expected_num_tasks=5
    )
    assert meta["num_episodes"] == 2 and meta["config"] == {"made_by": "test"}, f"meta {meta}"
    assert torch.equal(data["observation"], flat["observation"]), "loaded observations differ"
    buffer = make_replay_buffer(capacity=60, num_envs=E, sequence_length=3, batch_size=16)
    added = add_trajectories(buffer, data, num_columns=E)
    assert added == 12 and len(buffer) == 12, f"added {added}, buffer {len(buffer)}; expected 12 (14 // 3 * 3)"
    ends = buffer[:][SEGMENT_END_KEY][..., 0]  # [E columns, steps]
    assert ends[:, -1].all(), f"the last step of every column should be a segment end: {ends[:, -1].tolist()}"


def test_several_datasets_seed_one_buffer(tmp_path):
    keys = transitions_for_replay(collector_batch(0, 1)).keys(True, True)
    buffer = make_replay_buffer(capacity=90, num_envs=E, sequence_length=3, batch_size=16)
    for number in range(3):  # the paper's protocol seeds from one dataset per single-task agent
        flat = collector_batch(14 * number, 14)[0].select(*keys, strict=False)
        save_trajectory_dataset(tmp_path / f"ds{number}", flat, OBS, 4, 5, {})
        data, _ = load_trajectory_dataset(tmp_path / f"ds{number}", expected_obs_dim=OBS, expected_action_dim=4)
        added = add_trajectories(buffer, data, num_columns=E)
        assert added == 12, f"dataset {number}: added {added}, expected 12"
    assert len(buffer) == 36, f"buffer holds {len(buffer)} transitions, expected 3 x 12"
    ends = buffer[:][SEGMENT_END_KEY][..., 0]
    assert ends[:, [3, 7, 11]].all(), f"every dataset chunk should end with a segment end: {ends.tolist()}"
    check_slices(sample_sequences(buffer, 3))


def test_dataset_errors_name_the_problem(tmp_path):
    flat = collector_batch(0, 7)[0].select("observation", "action", "task_index", "is_init", "next")
    save_trajectory_dataset(tmp_path / "ds", flat, OBS, 4, 5, {})
    with pytest.raises(DatasetError, match="obs_dim = 30.*needs obs_dim = 12"):
        load_trajectory_dataset(tmp_path / "ds", expected_obs_dim=12, expected_action_dim=4)
    victim = next((tmp_path / "ds" / "data").glob("observation*"))
    victim.write_bytes(victim.read_bytes()[:-8] + b"\x00" * 8)
    with pytest.raises(DatasetError, match="checksum mismatch"):
        load_trajectory_dataset(tmp_path / "ds", expected_obs_dim=OBS, expected_action_dim=4)
    meta = json.loads((tmp_path / "ds" / "meta.json").read_text())
    meta["version"] = 99
    (tmp_path / "ds" / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="version 99"):
        load_trajectory_dataset(tmp_path / "ds", expected_obs_dim=OBS, expected_action_dim=4)
    with pytest.raises(DatasetError, match="no meta.json"):
        load_trajectory_dataset(tmp_path / "missing", expected_obs_dim=OBS, expected_action_dim=4)
    with pytest.raises(DatasetError, match="whole episodes"):
        save_trajectory_dataset(tmp_path / "ds2", flat[:5], OBS, 4, 5, {})


def test_bad_buffer_options_are_named():
    with pytest.raises(ValueError, match="storage = 'disk'"):
        make_replay_buffer(100, 2, 4, 8, storage="disk")
    with pytest.raises(ValueError, match="capacity = 3"):
        make_replay_buffer(3, 2, 4, 8)


def test_memmap_storage_holds_the_same_data(tmp_path):
    buffer = make_replay_buffer(60, E, 4, 16, storage="memmap", scratch_dir=tmp_path / "mm")
    buffer.extend(transitions_for_replay(collector_batch(0, 10)))
    assert list((tmp_path / "mm").rglob("*.memmap")), "memmap storage wrote no files"
    memory = make_replay_buffer(60, E, 4, 16)
    memory.extend(transitions_for_replay(collector_batch(0, 10)))
    assert torch.equal(buffer[:]["observation"], memory[:]["observation"]), "memmap and memory buffers differ"
    check_slices(sample_sequences(buffer, 4))


class _FakeEnv:
    """Stands in for a TorchRL env: `replay_bytes_per_transition` only reads `fake_tensordict()`."""

    def fake_tensordict(self):
        return collector_batch(0, 1)[:, 0]


def test_bytes_per_transition_match_the_filled_storage():
    estimate = replay_bytes_per_transition(_FakeEnv(), ("extra",))
    buffer = make_replay_buffer(60, E, 4, 16)
    buffer.extend(transitions_for_replay(collector_batch(0, 10), ("extra",)))
    stored = buffer.storage._storage  # private: TorchRL has no public size of a storage
    actual = stored.bytes() / stored.numel()
    assert estimate == pytest.approx(actual, rel=0.02), f"estimated {estimate} B per transition, stored {actual:.0f}"


def test_replay_device_auto_uses_the_gpu_only_when_the_replay_fits():
    gib = 2**30
    per = 4096  # bytes per transition
    fits = int(AUTO_GPU_SHARE * 10 * gib) // per  # capacity that just fits 10 GiB free
    cases = [
        # (setting, storage, env device, capacity, free bytes) -> device
        (("auto", "memory", "cuda:0", fits, 10 * gib), "cuda:0"),
        (("auto", "memory", "cuda:0", fits + 1, 10 * gib), "cpu"),
        (("auto", "memory", "cuda:0", 10, None), "cpu"),  # free memory unknown
        (("auto", "memmap", "cuda:0", 10, 10 * gib), "cpu"),
        (("auto", "memory", "cpu", 10, None), "cpu"),
        (("cpu", "memory", "cuda:0", 10, 10 * gib), "cpu"),
    ]
    for (setting, storage, env_device, capacity, free), expected in cases:
        device, note = choose_replay_device(setting, storage, env_device, capacity, per, free)
        assert str(device) == expected, f"{setting}/{storage}/{env_device}/{capacity}: got {device} ({note})"
        assert f"{capacity} transitions" in note


def test_bad_replay_devices_are_named():
    with pytest.raises(ValueError, match="replay device 'tpu' is invalid; must be one of 'auto', 'cpu'"):
        choose_replay_device("tpu", "memory", "cpu", 10, 100, None)
    with pytest.raises(ValueError, match="needs replay.storage 'memory' \\(got 'memmap'\\)"):
        choose_replay_device("cuda", "memmap", "cuda", 10, 100, None)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="'cuda:0' asked for, but CUDA is not available"):
            choose_replay_device("cuda:0", "memory", "cpu", 10, 100, None)
