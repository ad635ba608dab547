"""Done markers for cached, resumable pipeline stages.

A stage writes `stage_done.json` into its directory, atomically, after all of its outputs: the
marker names the stage, a fingerprint of everything that determined its outputs (its composed
config, and its inputs' fingerprints), when it finished and how long it took. A directory without
a marker holds an unfinished stage (a crash or kill): the stage runs again, resuming where it can.
A marker whose fingerprint differs from the current settings is refused with the keys that
changed, rather than silently reused or overwritten; keys that only the current settings have
(options added to the code since the stage ran) do not count as a change.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any

from envs.io_utils import atomic_write_text

MARKER = "stage_done.json"


class StageChangedError(ValueError):
    """A finished stage's outputs were made with other settings than the ones asked for now."""


def canonical(value: Any) -> Any:
    """`value` as plain JSON data (tuples -> lists, paths -> strings, sorted keys)."""
    return json.loads(json.dumps(value, sort_keys=True, default=str))


def digest(fingerprint: Any) -> str:
    """A short content hash of a fingerprint (what downstream stages record of their inputs)."""
    return hashlib.sha1(json.dumps(canonical(fingerprint), sort_keys=True).encode()).hexdigest()[:16]


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for key, item in value.items():
            out.update(_flat(item, f"{prefix}.{key}" if prefix else str(key)))
        return out
    return {prefix: value}


def completed(directory: str | Path, fingerprint: Any) -> dict[str, Any] | None:
    """The marker of a finished stage in `directory` with this fingerprint; None if unfinished.

    Raises StageChangedError, naming the changed keys, if the stage finished with other settings
    (keys new in `fingerprint` are accepted: options added since, at their defaults).
    """
    marker = Path(directory) / MARKER
    if not marker.is_file():
        return None
    data = json.loads(marker.read_text())
    old, new = _flat(data.get("fingerprint")), _flat(canonical(fingerprint))
    # Keys the finished stage did not have are options added to the code since, whose defaults
    # keep the old behaviour; a changed or removed key means other outputs.
    changed = sorted(key for key in old if key not in new or old[key] != new[key])
    if changed:
        raise StageChangedError(
            f"stage {data.get('stage')!r} in {directory} was finished with other settings (changed: "
            f"{', '.join(changed[:8])}{' ...' if len(changed) > 8 else ''}); delete {directory} to redo "
            "it, or run the pipeline in another directory"
        )
    return data


def mark_done(directory: str | Path, stage: str, fingerprint: Any, seconds: float, **extra: Any) -> dict[str, Any]:
    """Write the stage's marker (after its outputs) and return it."""
    data = {
        "stage": stage,
        "fingerprint": canonical(fingerprint),
        "digest": digest(fingerprint),
        "seconds": round(float(seconds), 3),
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        **canonical(extra),
    }
    Path(directory).mkdir(parents=True, exist_ok=True)
    atomic_write_text(Path(directory) / MARKER, json.dumps(data, indent=1) + "\n")
    return data
