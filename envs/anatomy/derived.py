"""Data derived from vasculatures (wall fields, pathfinders), built once and remembered by geometry.

One least-recently-used cache, keyed by the vasculatures' content digests (`vasculature_digest`),
the kind of product and the options it was built with. Equal geometry gives an equal key, so a
patient loaded twice shares its products; each kind keeps at most its own number of entries, so
a long session that meets many anatomies does not hold all of their GPU fields. Vasculatures are
treated as immutable once built: a changed geometry is a new key.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence
from typing import TypeVar

import numpy as np

from envs.anatomy.vasculature import Vasculature

T = TypeVar("T")

#: Entries each kind keeps: a batch's wall field is large (all its patients, on one device); a
#: single patient's field less so; pathfinders are small and asked for per patient; a checked wall
#: mesh (`envs.anatomy.mesh_walls`) is host arrays, kept so that a batch's fields share one load.
CAPACITY: dict[str, int] = {"walls": 4, "field": 4, "pathfinder": 64, "wall_mesh": 16}

_ENTRIES: OrderedDict[tuple, object] = OrderedDict()


def vasculature_digest(vasculature: Vasculature) -> str:
    """Content hash of the geometry (names, parents, points, radii, wall mesh bytes): equal lumens, equal digest."""
    digest = hashlib.sha1()
    if vasculature.wall_mesh is not None:
        digest.update(b"mesh|" + vasculature.wall_mesh.read_bytes())
    for name, vessel in vasculature.vessels.items():
        digest.update(f"{name}|{vessel.parent}|".encode())
        digest.update(np.ascontiguousarray(vessel.points_mm, dtype=np.float64).tobytes())
        digest.update(np.ascontiguousarray(vessel.radii_mm, dtype=np.float64).tobytes())
    return digest.hexdigest()


def derived(
    kind: str, vasculatures: Vasculature | Sequence[Vasculature], options: Hashable, build: Callable[[], T]
) -> T:
    """`build()`'s product for these vasculatures and options, built on the first request only."""
    if kind not in CAPACITY:
        raise ValueError(f"derived-data kind {kind!r} is invalid; must be one of {sorted(CAPACITY)}")
    group = (vasculatures,) if isinstance(vasculatures, Vasculature) else tuple(vasculatures)
    key = (kind, tuple(vasculature_digest(v) for v in group), options)
    if key in _ENTRIES:
        _ENTRIES.move_to_end(key)
        return _ENTRIES[key]
    product = build()
    _ENTRIES[key] = product
    same_kind = [k for k in _ENTRIES if k[0] == kind]
    for old in same_kind[: max(0, len(same_kind) - CAPACITY[kind])]:
        del _ENTRIES[old]
    return product


def clear() -> None:
    """Forget every derived product (frees their memory once nothing else holds them)."""
    _ENTRIES.clear()
