"""Device units → SI: a decoded scan answer becomes a :class:`roompose.core.types.Scan`.

NAV-350 (``mNPOSGetData``/``mNLMDGetData``): ranges mm → m (0 = no return → NaN), angles
mdeg → rad (beam i at startAngle + i·angleRes, counter-clockwise), pose mm/mdeg → m/rad
wrapped to (−π, π], beam spacing in time 125 ms / 1440.
``sSN LMDscandata`` (LMS1xx and friends): angles in 1/10000°, ranges scaled by the channel's
scale factor (mm), time between beams from the telegram's scan frequency and angular step.
"""

from __future__ import annotations

import math

import numpy as np

from roompose.core.types import (
    NAV350_MAX_RANGE_M,
    NAV350_MIN_RANGE_M,
    NAV350_SCAN_PERIOD_S,
    DevicePose,
    FloatArray,
    ReflectorObservation,
    Scan,
    wrap_angle,
)
from roompose.errors import DecodeError
from roompose.nav350.codec import decode_payload
from roompose.nav350.framing import Dialect
from roompose.nav350.messages import Channel, PoseDataAnswer, Reflector, ScanDataTelegram

MDEG = math.pi / 180_000.0
LMD_ANGLE_UNIT = math.pi / 1_800_000.0  # 1/10000 degree
#: Physical reach of the LMS1xx family; the range limits of a converted LMDscandata frame.
LMD_RANGE_MIN_M = 0.05
LMD_RANGE_MAX_M = 80.0


def mdeg_to_rad(phi: int) -> float:
    """Device angle in mdeg (any integer, usually 0…360000) → rad wrapped to (−π, π].

    Wrapped in integers first so that 180000 mdeg is exactly π, never −π by rounding.
    """
    w = phi % 360_000
    if w > 180_000:
        w -= 360_000
    return min(math.radians(w / 1000.0), math.pi)


def _ranges_m(ch: Channel) -> FloatArray:
    r = ch.data.astype(np.float64)
    if ch.scale_factor != 1.0 or ch.scale_offset != 0.0:
        r = r * ch.scale_factor + ch.scale_offset
    r *= 1e-3
    r[ch.data == 0] = np.nan
    return r


def _reflector(refl: Reflector) -> ReflectorObservation:
    x = y = dist = bearing = None
    if refl.polar is not None:
        dist = refl.polar[0] * 1e-3
        bearing = mdeg_to_rad(refl.polar[1])
        x, y = dist * math.cos(bearing), dist * math.sin(bearing)
    elif refl.cartesian is not None:
        x, y = refl.cartesian[0] * 1e-3, refl.cartesian[1] * 1e-3
    o = refl.opt
    return ReflectorObservation(
        x=x,
        y=y,
        distance=dist,
        bearing=bearing,
        global_id=o.global_id if o else None,
        local_id=o.local_id if o else None,
        quality=o.quality if o else None,
        size=o.size * 1e-3 if o else None,
    )


def device_pose(answer: PoseDataAnswer) -> DevicePose | None:
    """The device's own pose in m/rad, or None when the answer has no valid pose."""
    p = answer.pose
    if p is None:
        return None
    o = answer.pose_opt
    return DevicePose(
        x=p.x * 1e-3,
        y=p.y * 1e-3,
        theta=mdeg_to_rad(p.phi),
        reflectors_used=o.quant_used_reflectors if o else None,
        mean_deviation=o.mean_dev * 1e-3 if o else None,
        nav_mode=o.nav_mode if o else None,
        timestamp_ms=o.timestamp if o else None,
    )


def _nav_scan(a: PoseDataAnswer) -> Scan:
    d = a.dist
    if d is None:
        raise DecodeError(f"sAN {a.command} has no DIST1 channel (mask {a.mask})")
    n = int(d.data.size)
    if n == 0:
        raise DecodeError("DIST1 channel holds no values")
    rssi = a.rssi.data.astype(np.float64) if a.rssi is not None else None
    if rssi is not None and rssi.size != n:
        rssi = None  # a channel of another length cannot be aligned beam by beam
    refl = tuple(_reflector(r) for r in a.landmarks.reflectors) if a.landmarks else ()
    return Scan(
        ranges=_ranges_m(d),
        angle_start=mdeg_to_rad(d.start_angle),
        angle_step=d.angle_res * MDEG,
        stamp_ms=int(d.timestamp_start),
        # One revolution per scan, whatever the angular step.
        time_increment=NAV350_SCAN_PERIOD_S * (d.angle_res / 360_000.0),
        range_min=NAV350_MIN_RANGE_M,
        range_max=NAV350_MAX_RANGE_M,
        rssi=rssi,
        device_pose=device_pose(a),
        reflectors=refl,
    )


def _lmd_scan(t: ScanDataTelegram) -> Scan:
    d = next((c for c in t.channels16 if c.name == "DIST1"), None)
    if d is None:
        raise DecodeError("sSN LMDscandata has no DIST1 channel")
    rssi_ch = next((c for c in t.channels16 + t.channels8 if c.name == "RSSI1"), None)
    rssi = rssi_ch.data.astype(np.float64) if rssi_ch is not None else None
    if rssi is not None and rssi.size != d.data.size:
        rssi = None
    step_deg = d.angle_res / 10_000.0
    time_inc = 100.0 / t.scan_frequency * (step_deg / 360.0) if t.scan_frequency > 0 else 0.0
    return Scan(
        ranges=_ranges_m(d),
        angle_start=wrap_angle(d.start_angle * LMD_ANGLE_UNIT),
        angle_step=d.angle_res * LMD_ANGLE_UNIT,
        stamp_ms=int(t.time_since_start_us // 1000),
        time_increment=time_inc,
        range_min=LMD_RANGE_MIN_M,
        range_max=LMD_RANGE_MAX_M,
        rssi=rssi,
    )


def to_scan(answer: PoseDataAnswer | ScanDataTelegram) -> Scan:
    """SI scan of a decoded ``mNPOSGetData``/``mNLMDGetData`` answer or LMDscandata telegram.

    Raises :class:`DecodeError` when the message holds no range channel (e.g. mask 0).
    """
    if isinstance(answer, PoseDataAnswer):
        return _nav_scan(answer)
    if isinstance(answer, ScanDataTelegram):
        return _lmd_scan(answer)
    raise DecodeError(f"{type(answer).__name__} carries no scan")


def decode_scan(payload: bytes, dialect: Dialect) -> Scan:
    """SI scan of a scan answer's payload, as framed: :func:`decode_payload` then
    :func:`to_scan`. Raises :class:`DecodeError` for a malformed payload or one without a
    range channel."""
    msg = decode_payload(payload, dialect)
    if not isinstance(msg, PoseDataAnswer | ScanDataTelegram):
        raise DecodeError(f"{type(msg).__name__} carries no scan")
    return to_scan(msg)
