"""Which live instance should own which sensor: bounded-load rendezvous hashing (pure).

Every instance computes the same placement from the same live list, so no coordinator is
needed: the lease table only has to arbitrate the moments when two views differ.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterable, Mapping


def affinity(sensor: str, instance: str) -> int:
    """A stable pseudo-random score of the pair (the same on every host and run)."""
    digest = hashlib.blake2b(f"{sensor}\0{instance}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def place(sensors: Iterable[str], instances: Iterable[str]) -> dict[str, str]:
    """Assign each sensor to one instance, at most ⌈N / live⌉ per instance.

    Pairs are taken in descending affinity and a pair is used while its sensor is unassigned
    and its instance below the cap. An instance that leaves frees only its own sensors (plus
    the few that overflowed the old, smaller cap); one that joins takes only pairs it scores
    highest on — close to the ⌈N / live⌉ moves the even spread needs. Empty without instances.
    """
    sensor_ids = sorted(set(sensors))
    live = sorted(set(instances))
    if not live or not sensor_ids:
        return {}
    cap = math.ceil(len(sensor_ids) / len(live))
    pairs = sorted(
        ((affinity(s, i), s, i) for s in sensor_ids for i in live), key=lambda p: (-p[0], p[1], p[2])
    )
    out: dict[str, str] = {}
    load = dict.fromkeys(live, 0)
    for _score, s, i in pairs:
        if s in out or load[i] >= cap:
            continue
        out[s] = i
        load[i] += 1
        if len(out) == len(sensor_ids):
            break
    return out


def moved(before: Mapping[str, str], after: Mapping[str, str]) -> set[str]:
    """Sensors whose owner differs between two placements (present in both)."""
    return {s for s in before.keys() & after.keys() if before[s] != after[s]}
