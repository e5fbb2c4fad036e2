"""The one ISO 8601 UTC formatter of every timestamp the service writes (``…Z``)."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Literal


def iso_utc(t: float | datetime, *, precision: Literal["ms", "us"] = "ms") -> str:
    """UTC ISO 8601 with a ``Z`` suffix; ``t`` is UNIX seconds or an aware datetime.

    Pose stamps and VDA 5050 headers carry milliseconds; stored records (rooms, surveys)
    keep the database's microseconds, so a client can compare them with what it stored.
    """
    d = datetime.fromtimestamp(t, UTC) if isinstance(t, (int, float)) else t.astimezone(UTC)
    text = d.strftime("%Y-%m-%dT%H:%M:%S.%f")
    return (text[:-3] if precision == "ms" else text) + "Z"
