"""The one ISO 8601 UTC formatter of every timestamp the service writes (``…Z``)."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Literal


def iso_utc(t: float | datetime, *, precision: Literal["ms", "us"] = "ms") -> str:
    """UTC ISO 8601 with a ``Z`` suffix; ``t`` is UNIX seconds or an aware datetime.

    ``ms`` (pose stamps, VDA 5050 headers): always three decimals. ``us`` (stored records:
    rooms, surveys): the database's microseconds, left out when zero (``isoformat``).
    """
    d = datetime.fromtimestamp(t, UTC) if isinstance(t, (int, float)) else t.astimezone(UTC)
    if precision == "us":
        return d.replace(tzinfo=None).isoformat() + "Z"
    return d.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"
