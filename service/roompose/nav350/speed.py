"""SI ↔ device units for ``mNPOSSetSpeed`` (the vehicle's velocity fed to the NAV-350).

The device takes vx, vy in mm/s (i16) and omega in mdeg/s (i32) with a u32 ms timestamp on
its own clock. Values are rounded to the device's units and clamped to the argument widths
(±32.767 m/s is beyond any forklift, so clamping only guards against garbage).
"""

from __future__ import annotations

import math

from roompose.nav350.messages import COORD_BASE_VEHICLE, SetSpeedRequest

_MDEG_PER_RAD = 180_000.0 / math.pi


def _clamp(v: float, limit: int) -> int:
    return max(-limit, min(limit, round(v)))


def speed_request(
    vx_m_s: float,
    vy_m_s: float,
    omega_rad_s: float,
    stamp_ms: int,
    coord_base: int = COORD_BASE_VEHICLE,
) -> SetSpeedRequest:
    """The ``mNPOSSetSpeed`` request for a velocity in SI units; ValueError when not finite."""
    if not all(math.isfinite(v) for v in (vx_m_s, vy_m_s, omega_rad_s)):
        raise ValueError("speed must be finite")
    lim_v = SetSpeedRequest.SPEED_LIMIT_MM_S
    return SetSpeedRequest(
        vx=_clamp(vx_m_s * 1000.0, lim_v),
        vy=_clamp(vy_m_s * 1000.0, lim_v),
        omega=_clamp(omega_rad_s * _MDEG_PER_RAD, SetSpeedRequest.OMEGA_LIMIT_MDEG_S),
        timestamp=int(stamp_ms) & 0xFFFFFFFF,  # the device clock is a wrapping u32
        coord_base=coord_base,
    )


def speed_si(req: SetSpeedRequest) -> tuple[float, float, float]:
    """(vx m/s, vy m/s, omega rad/s) of a request, in the frame its ``coord_base`` names."""
    return (req.vx / 1000.0, req.vy / 1000.0, req.omega / _MDEG_PER_RAD)


__all__ = ["speed_request", "speed_si"]
