"""Real ``roompose serve`` processes sharing one PostgreSQL database, and the emulators their
sensors poll (in the test's own event loop, so their session logs are read directly)."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import httpx

# The harness lives in the package: ``roompose bench --only cluster`` drives the same.
from roompose.benchmarks.cluster import LEASE_S, Cluster, Instance, emulators, seed_room

__all__ = ["LEASE_S", "Cluster", "Instance", "dump_logs", "emulators", "get_json", "overlaps",
           "owners", "seed_room"]


async def get_json(client: httpx.AsyncClient, url: str) -> Any:
    r = await client.get(url, timeout=5)
    r.raise_for_status()
    return r.json()


async def owners(client: httpx.AsyncClient, inst: Instance) -> dict[str, str | None]:
    """sensor → owner as ``inst`` reports it."""
    rows = await get_json(client, f"{inst.url}/api/v1/sensors")
    return {r["id"]: r.get("owner") for r in rows}


def overlaps(spans: Sequence[Any]) -> list[tuple[int, int]]:
    """Pairs of sessions of one device whose request intervals overlap (pure)."""
    talk = sorted(
        (s.first_request, s.last_request, s.index) for s in spans if s.first_request is not None
    )
    out = []
    for (_a0, a1, ai), (b0, _b1, bi) in itertools.pairwise(talk):
        if b0 <= a1:
            out.append((ai, bi))
    return out


def dump_logs(cluster: Cluster) -> str:
    return cluster.logs()
