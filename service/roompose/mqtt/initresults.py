"""What became of each ``initPosition``, for ``{prefix}/{sensor}/actions``.

VDA 5050 reports an instant action's outcome only in ``state``, which is off by default (the
vehicle's own adapter owns it), so a rejected or failed ``initPosition`` was invisible to the
controller. And an accepted one is only a seed: the localizer may find the scan does not fit
it and relocalize elsewhere. :class:`InitWatch` follows each accepted seed over the next pose
messages and says whether tracking confirmed it or overrode it. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

InitOutcome = Literal["accepted", "rejected", "failed", "confirmed", "overridden", "unconfirmed"]

#: A seed counts as confirmed when the first tracking pose after it is this close (m, rad):
#: the service seeds with σ 0.25 m / 0.1 rad, so 2 m / 0.5 rad is far outside that.
CONFIRM_DIST_M = 2.0
CONFIRM_DTHETA = 0.5
#: Without a tracking pose this long after the seed, it is reported as unconfirmed.
CONFIRM_WINDOW_S = 10.0


@dataclass(frozen=True, slots=True)
class InitResult:
    """One outcome of one ``initPosition`` (the payload of ``{prefix}/{sensor}/actions``)."""

    sensor: str
    action_id: str
    action_type: str
    result: InitOutcome
    reason: str = ""
    x: float | None = None
    y: float | None = None
    theta: float | None = None

    def as_dict(self, stamp: str) -> dict[str, Any]:
        out: dict[str, Any] = {
            "sensor": self.sensor,
            "action_id": self.action_id,
            "action_type": self.action_type,
            "result": self.result,
            "reason": self.reason,
            "stamp": stamp,
        }
        if self.x is not None and self.y is not None and self.theta is not None:
            out["pose"] = {"x": self.x, "y": self.y, "theta": self.theta}
        return out


@dataclass(slots=True)
class _Pending:
    action_id: str
    action_type: str
    x: float
    y: float
    theta: float
    since: float  # wall time (s) the seed was applied
    since_iso: str  # the same as a pose-message stamp, to skip frames scanned before it


class InitWatch:
    """Follows accepted seeds until a tracking pose confirms or overrides them."""

    def __init__(self, window_s: float = CONFIRM_WINDOW_S) -> None:
        self.window_s = window_s
        self._pending: dict[str, _Pending] = {}

    def accepted(
        self, sensor: str, action_id: str, action_type: str, x: float, y: float, theta: float,
        *, now: float, now_iso: str,
    ) -> None:
        # A newer seed replaces an older one still being watched: only the last one counts.
        self._pending[sensor] = _Pending(action_id, action_type, x, y, theta, now, now_iso)

    def on_pose(self, msg: Mapping[str, Any], *, now: float) -> InitResult | None:
        """The outcome this pose message decides, if any."""
        sensor = str(msg.get("sensor"))
        p = self._pending.get(sensor)
        if p is None:
            return None
        stamp = msg.get("stamp")
        if isinstance(stamp, str) and stamp < p.since_iso:
            return None  # scanned before the seed was applied
        status = msg.get("status")
        x, y, th = msg.get("x"), msg.get("y"), msg.get("theta")
        finite = all(isinstance(v, int | float) and math.isfinite(v) for v in (x, y, th))
        if status == "tracking" and finite:
            assert isinstance(x, int | float) and isinstance(y, int | float)
            assert isinstance(th, int | float)
            del self._pending[sensor]
            dist = math.hypot(x - p.x, y - p.y)
            dth = abs(math.remainder(th - p.theta, math.tau))
            pose = {"x": float(x), "y": float(y), "theta": float(th)}
            if dist <= CONFIRM_DIST_M and dth <= CONFIRM_DTHETA:
                return InitResult(sensor, p.action_id, p.action_type, "confirmed",
                                  f"tracking {dist:.2f} m / {math.degrees(dth):.1f}° from the "
                                  "given pose", **pose)
            return InitResult(sensor, p.action_id, p.action_type, "overridden",
                              f"relocalization tracks {dist:.2f} m / {math.degrees(dth):.1f}° "
                              "away from the given pose", **pose)
        if now - p.since > self.window_s:
            del self._pending[sensor]
            why = msg.get("reason") or status
            return InitResult(sensor, p.action_id, p.action_type, "unconfirmed",
                              f"no tracking pose within {self.window_s:g} s ({why})")
        return None
