"""Replay of sub-trajectories for recurrent agents, and trajectory datasets on disk.

Online data from E batched environments is stored in a two-dimensional TorchRL storage
([capacity / E rows of time, E columns], `LazyTensorStorage` in memory or `LazyMemmapStorage`
memory-mapped on disk for up to 1e7 transitions), so each environment's steps stay contiguous
across collector batches, and a `SliceSampler` draws sub-trajectories that never cross an
episode end (R2D2-style sequence replay, Kapturowski et al. 2019). Samples come back as [B, T]
(`output_layout="batch_time"`); episodes shorter than T are padded and flagged by
("collector", "mask"). Ends are `("next", "done")` or `SEGMENT_END_KEY`, which marks a break in a
column's data that is not an episode end (a resumed run, or a dataset cut into columns).

Datasets (`save_trajectory_dataset` / `load_trajectory_dataset`) are TensorDict memory-mapped
directories of whole episodes with a `meta.json` naming the format version, the dimensions, the
producing config and a checksum of every stored file, so that a dataset made by an incompatible
config, or a damaged one, is refused with a clear error.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, SliceSampler, TensorDictReplayBuffer

from envs.io_utils import atomic_write_text
from kernels.checks import require_valid

SEGMENT_END_KEY = "segment_end"
STORAGE_KINDS = ("memory", "memmap")
DATASET_VERSION = 1
DATASET_META = "meta.json"
DATASET_DATA = "data"

#: The keys a transition keeps in replay (the environment's extras are for logging only).
TRANSITION_KEYS: tuple = (
    "observation",
    "task_index",
    "is_init",
    "action",
    SEGMENT_END_KEY,
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)


class DatasetError(ValueError):
    """A trajectory dataset that is missing, damaged, or made by an incompatible configuration."""


#: `replay.device` settings: "auto", "cpu", or a CUDA device ("cuda", "cuda:1").
REPLAY_DEVICE_CHOICES = "'auto', 'cpu', 'cuda' or 'cuda:N'"
#: "auto" keeps replay in GPU memory only while it takes at most this share of the GPU's free memory.
AUTO_GPU_SHARE = 0.5


def parse_replay_device(setting: str) -> str:
    """Validate a `replay.device` setting; returns it normalised ("auto", "cpu", "cuda:N" or "cuda")."""
    if setting == "auto":
        return setting
    try:
        device = torch.device(setting)
    except (RuntimeError, TypeError):
        device = None
    if device is None or device.type not in ("cpu", "cuda"):
        raise ValueError(f"replay device {setting!r} is invalid; must be one of {REPLAY_DEVICE_CHOICES}")
    return str(device)


def choose_replay_device(
    setting: str,
    storage: str,
    env_device: str | torch.device,
    capacity: int,
    bytes_per_transition: int,
    free_gpu_bytes: int | None,
) -> tuple[torch.device, str]:
    """Where the replay storage lives, and why (a sentence for the run log).

    GPU memory removes the host-side gather and the host-to-device copy of every sampled batch
    (a [B, T] batch of the stEVE-size SAC carries 16 MB of stored LSTM state). "auto" picks the
    environment's CUDA device when the storage is in memory (not memory-mapped) and the full
    capacity fits in `AUTO_GPU_SHARE` of the free GPU memory (`free_gpu_bytes`, measured after
    the simulator and the agent were built), else the host.
    """
    setting = parse_replay_device(setting)
    need = capacity * bytes_per_transition
    need_text = f"{capacity} transitions x {bytes_per_transition} B = {need / 2**30:.2f} GiB"
    if setting == "cpu":
        return torch.device("cpu"), f"replay in host memory ({need_text}; replay.device=cpu)"
    if setting != "auto":
        if storage != "memory":
            raise ValueError(
                f"replay device {setting!r} needs replay.storage 'memory' (got {storage!r}); "
                "a memory-mapped replay lives on the host: use replay.device=auto or cpu"
            )
        if not torch.cuda.is_available():
            raise ValueError(f"replay device {setting!r} asked for, but CUDA is not available; use 'auto' or 'cpu'")
        return torch.device(setting), f"replay on {setting} ({need_text}; replay.device={setting})"
    env_device = torch.device(env_device)
    if env_device.type != "cuda":
        return torch.device("cpu"), f"replay in host memory ({need_text}; auto: the environment is on the CPU)"
    if storage != "memory":
        return torch.device("cpu"), f"replay in host memory ({need_text}; auto: storage is {storage!r})"
    if free_gpu_bytes is None or need > AUTO_GPU_SHARE * free_gpu_bytes:
        free_text = "unknown" if free_gpu_bytes is None else f"{free_gpu_bytes / 2**30:.1f} GiB"
        return torch.device("cpu"), (
            f"replay in host memory ({need_text}; auto: more than {AUTO_GPU_SHARE:.0%} of the {free_text} free on "
            f"{env_device})"
        )
    return env_device, (
        f"replay on {env_device} ({need_text}; auto: within {AUTO_GPU_SHARE:.0%} of the "
        f"{free_gpu_bytes / 2**30:.1f} GiB free)"
    )


def replay_bytes_per_transition(env, extra_keys: Sequence = ()) -> int:
    """Bytes one stored transition of `env` takes (the replay keys + `extra_keys`, and the buffer's index)."""
    fake = env.fake_tensordict()
    if fake.ndim == 0:
        fake = fake.unsqueeze(0)
    fake = fake.reshape(-1)
    stored = transitions_for_replay(fake, extra_keys)
    return int(stored.bytes() // fake.shape[0]) + 8  # + the int64 "index" the buffer stores per item


def free_gpu_bytes(device: str | torch.device) -> int | None:
    """Free memory of a CUDA device in bytes (None on other devices)."""
    device = torch.device(device)
    if device.type != "cuda" or not torch.cuda.is_available():
        return None
    return int(torch.cuda.mem_get_info(device)[0])


def replay_device_for(
    setting: str, storage: str, env, capacity: int, extra_keys: Sequence = ()
) -> tuple[torch.device, str]:
    """`choose_replay_device` for a replay of `capacity` transitions of `env` (+ `extra_keys`), now."""
    per_transition = replay_bytes_per_transition(env, extra_keys)
    return choose_replay_device(setting, storage, env.device, capacity, per_transition, free_gpu_bytes(env.device))


def make_replay_buffer(
    capacity: int,
    num_envs: int,
    sequence_length: int,
    batch_size: int,
    storage: str = "memory",
    scratch_dir: str | Path | None = None,
    device: str | torch.device = "cpu",
) -> TensorDictReplayBuffer:
    """A buffer of `capacity` transitions in `num_envs` columns; `sample()` gives [batch_size, T]."""
    checks = [
        (
            "capacity",
            isinstance(capacity, int) and capacity >= num_envs * sequence_length,
            f"an int >= num_envs * sequence_length = {num_envs * sequence_length}",
        ),
        ("capacity", capacity <= 10**8, "<= 1e8 transitions"),
        ("num_envs", isinstance(num_envs, int) and num_envs >= 1, "an int >= 1"),
        ("sequence_length", isinstance(sequence_length, int) and sequence_length >= 1, "an int >= 1"),
        ("batch_size", isinstance(batch_size, int) and batch_size >= 1, "an int >= 1 (sub-trajectories)"),
        ("storage", storage in STORAGE_KINDS, f"one of {STORAGE_KINDS}"),
    ]
    values = {
        "capacity": capacity,
        "num_envs": num_envs,
        "sequence_length": sequence_length,
        "batch_size": batch_size,
        "storage": storage,
    }
    require_valid("replay ", checks, values)
    rows = capacity // num_envs
    if storage == "memmap":
        if scratch_dir is None:
            raise ValueError("replay storage 'memmap' needs a scratch_dir for its files")
        store = LazyMemmapStorage(rows * num_envs, ndim=2, scratch_dir=str(scratch_dir), device=device)
    else:
        store = LazyTensorStorage(rows * num_envs, ndim=2, device=device)
    sampler = SliceSampler(
        slice_len=sequence_length,
        end_keys=[("next", "done"), SEGMENT_END_KEY],
        strict_length=False,
        output_layout="batch_time",
        init_key=None,  # keep the stored "is_init": it tells episode starts from slice starts
        truncated_key=None,  # keep the environment's truncation flags
        # Episode boundaries are found once per extend (the sampler drops the cache on every extend)
        # instead of by a scan of the whole storage at every update.
        cache_values=True,
    )
    return TensorDictReplayBuffer(storage=store, sampler=sampler, batch_size=batch_size * sequence_length)


def transitions_for_replay(batch: TensorDictBase, extra_keys: Sequence = ()) -> TensorDictBase:
    """The replay keys of a collector batch [E, T] (+ `extra_keys`: recurrent state), with "segment_end"."""
    out = batch.select(*(k for k in TRANSITION_KEYS if k != SEGMENT_END_KEY), *extra_keys)
    out.set(SEGMENT_END_KEY, torch.zeros(*batch.shape, 1, dtype=torch.bool, device=batch.device))
    return out


def rows_written(buffer: TensorDictReplayBuffer) -> int:
    """Time rows written so far (the storage's write cursor counts rows, not transitions)."""
    return int(buffer.write_count)


def mark_column_ends(buffer: TensorDictReplayBuffer) -> None:
    """Mark the newest stored step of every column as a segment end.

    A resumed run restarts its environments, so the episodes in progress when the checkpoint was
    written stop there; without the mark, a sampled slice would join them to the new episodes.
    """
    if len(buffer) == 0:
        return
    storage = buffer.storage
    rows = storage.shape[0]
    last_row = (rows_written(buffer) - 1) % rows
    storage._storage[SEGMENT_END_KEY][last_row] = True  # private: TorchRL has no public per-item write
    buffer.sampler._cache.clear()  # the cached episode boundaries predate the new ends


def sample_sequences(buffer: TensorDictReplayBuffer, sequence_length: int) -> TensorDictBase:
    """One [B, T] batch; raises if the buffer is empty, naming what is needed."""
    if len(buffer) == 0:
        raise ValueError("the replay buffer is empty; collect (heat-up) steps before updating")
    sample = buffer.sample()
    if sample.ndim != 2:
        sample = sample.reshape(-1, sequence_length)
    return sample


# ------------------------------------------------------------------------------------ datasets
def _file_digest(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _data_files(data_dir: Path) -> list[Path]:
    return sorted(p for p in data_dir.rglob("*") if p.is_file())


def save_trajectory_dataset(
    path: str | Path,
    episodes: TensorDictBase,
    obs_dim: int,
    action_dim: int,
    num_tasks: int,
    config: dict[str, Any],
    task_names: Sequence[str] | None = None,
) -> Path:
    """Write flat transitions [N] (whole episodes, contiguous, ending with ("next", "done")) as a dataset.

    The data are memory-mapped under `path/data`; `path/meta.json` (written last, atomically) holds
    the version, dimensions, episode count, the names its "task_index" values stand for
    (`task_names`, one per index), the producing `config` and file checksums, so a dataset whose
    meta is missing was not finished.
    """
    if task_names is not None and len(task_names) != num_tasks:
        raise DatasetError(f"task_names {list(task_names)} must name each of the {num_tasks} task indices")
    path = Path(path)
    if (path / DATASET_META).exists():
        raise DatasetError(f"{path}: a dataset already exists here; choose another path")
    if episodes.ndim != 1:
        raise DatasetError(f"episodes must be flat [N] transitions, got batch shape {list(episodes.shape)}")
    done = episodes["next", "done"].reshape(-1)
    if len(done) == 0 or not bool(done[-1]):
        raise DatasetError("episodes must end with a done transition (whole episodes only)")
    episodes = episodes.clone()
    episodes.set(SEGMENT_END_KEY, done.clone().reshape(-1, 1))
    data_dir = path / DATASET_DATA
    episodes.memmap_(data_dir)
    files = {str(p.relative_to(data_dir)): _file_digest(p) for p in _data_files(data_dir)}
    meta = {
        "format": "thrombonav-trajectories",
        "version": DATASET_VERSION,
        "obs_dim": int(obs_dim),
        "action_dim": int(action_dim),
        "num_tasks": int(num_tasks),
        **({"task_names": list(task_names)} if task_names is not None else {}),
        "num_transitions": int(episodes.shape[0]),
        "num_episodes": int(done.sum()),
        "keys": sorted(str(k) for k in episodes.keys(True, True)),
        "config": config,
        "sha256": files,
    }
    atomic_write_text(path / DATASET_META, json.dumps(meta, indent=2, sort_keys=True))
    return path


def dataset_task_names(meta: dict[str, Any]) -> tuple[str, ...]:
    """The task names of a dataset's "task_index" values; datasets without them used the five shipped tasks."""
    from envs.tasks import TASK_NAMES

    return tuple(meta.get("task_names") or TASK_NAMES[: int(meta.get("num_tasks", len(TASK_NAMES)))])


def remap_task_index(data: TensorDictBase, meta: dict[str, Any], task_names: Sequence[str], path) -> TensorDictBase:
    """`data` with its "task_index" values moved to their positions in `task_names`, matched by name."""
    stored = dataset_task_names(meta)
    absent = [name for name in stored if name not in task_names]
    if absent:
        raise DatasetError(
            f"{path}: holds episodes of task(s) {absent}, which this run lacks (its tasks: {list(task_names)})"
        )
    lookup = torch.tensor([list(task_names).index(name) for name in stored], dtype=torch.long)
    for key in ("task_index", ("next", "task_index")):
        if key in data.keys(True, True):
            index = data.get(key)
            data.set(key, lookup.to(index.device)[index.long()].to(index.dtype))
    return data


def load_trajectory_dataset(
    path: str | Path,
    expected_obs_dim: int,
    expected_action_dim: int,
    expected_num_tasks: int | None = None,
    verify: bool = True,
) -> tuple[TensorDictBase, dict[str, Any]]:
    """Load (transitions [N], meta) of a dataset; incompatible or damaged ones raise `DatasetError`."""
    path = Path(path)
    meta_path = path / DATASET_META
    if not meta_path.is_file():
        raise DatasetError(f"{path}: no {DATASET_META}; not a trajectory dataset, or its writing did not finish")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DatasetError(f"{meta_path}: unreadable ({err})") from err
    if meta.get("format") != "thrombonav-trajectories" or meta.get("version") != DATASET_VERSION:
        raise DatasetError(
            f"{meta_path}: format {meta.get('format')!r} version {meta.get('version')!r}; "
            f"this code reads 'thrombonav-trajectories' version {DATASET_VERSION}"
        )
    expected = {
        "obs_dim": expected_obs_dim,
        "action_dim": expected_action_dim,
        "num_tasks": expected_num_tasks,
    }
    for name, value in expected.items():
        if value is not None and meta.get(name) != value:
            raise DatasetError(
                f"{path}: made with {name} = {meta.get(name)}, but this run needs {name} = {value} "
                f"(dataset config: {json.dumps(meta.get('config'))[:300]})"
            )
    data_dir = path / DATASET_DATA
    if verify:
        stored = meta.get("sha256", {})
        present = {str(p.relative_to(data_dir)) for p in _data_files(data_dir)} if data_dir.is_dir() else set()
        missing = sorted(set(stored) - present)
        if missing:
            raise DatasetError(f"{path}: damaged dataset, missing file(s) {missing[:5]}")
        for name, digest in stored.items():
            if _file_digest(data_dir / name) != digest:
                raise DatasetError(f"{path}: damaged dataset, checksum mismatch in {name}")
    try:
        data = TensorDict.load_memmap(data_dir)
    except Exception as err:  # tensordict raises several types for a broken directory
        raise DatasetError(f"{path}: damaged dataset, cannot load its data ({err})") from err
    if data.shape != torch.Size([meta["num_transitions"]]):
        raise DatasetError(
            f"{path}: damaged dataset, {list(data.shape)} transitions but meta says {meta['num_transitions']}"
        )
    for key, width in (("observation", meta["obs_dim"]), ("action", meta["action_dim"])):
        if data[key].shape[-1] != width:
            raise DatasetError(f"{path}: damaged dataset, {key} has width {data[key].shape[-1]}, meta says {width}")
    return data, meta


def add_trajectories(
    buffer: TensorDictReplayBuffer, transitions: TensorDictBase, num_columns: int | None = None
) -> int:
    """Add dataset transitions [N] (episodes contiguous) to `buffer`; returns how many were added.

    A 1-D storage takes them as they are. A 2-D storage of E = `num_columns` columns (the training
    run's number of environments; taken from the storage once it holds data) gets the stream cut
    into E contiguous chunks, each ending with a segment end, so no slice joins two chunks; the last
    N mod E transitions are dropped. The dataset must carry every key the buffer stores.
    """
    if len(buffer) > 0:
        # the buffer writes "index" itself, and segment ends are added below where a dataset has none
        stored_keys = set(buffer.storage[0].keys(True, True)) - {"index", SEGMENT_END_KEY}
        missing = sorted(str(k) for k in stored_keys - set(transitions.keys(True, True)))
        if missing:
            raise DatasetError(f"dataset lacks key(s) {missing} that the replay buffer stores")
        transitions = transitions.select(*stored_keys, *([SEGMENT_END_KEY] if SEGMENT_END_KEY in transitions else []))
    storage = buffer.storage
    if getattr(storage, "ndim", 1) == 1:
        buffer.extend(transitions.to(storage.device))
        return int(transitions.shape[0])
    if len(buffer) > 0:
        num_columns = int(storage.shape[1])
    if num_columns is None or num_columns < 1:
        raise ValueError(f"num_columns = {num_columns!r}: a 2-D replay buffer needs its column count (>= 1)")
    steps = transitions.shape[0] // num_columns
    if steps == 0:
        raise DatasetError(f"dataset of {transitions.shape[0]} transitions is smaller than {num_columns} columns")
    chunked = transitions[: steps * num_columns].reshape(num_columns, steps).clone()
    if SEGMENT_END_KEY not in chunked.keys():
        chunked.set(SEGMENT_END_KEY, chunked["next", "done"].clone())
    chunked[SEGMENT_END_KEY][:, -1] = True
    buffer.extend(chunked.to(buffer.storage.device))
    return int(steps * num_columns)
