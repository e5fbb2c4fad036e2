"""The messages that cross the worker pipe every frame survive pack / unpack field for field.

They pickle as their constructors' arguments (``__reduce__``): a field left out of, or out of
order in, one of those would arrive as its default or in another field's place.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from roompose.core.odometry import OdometryWindow
from roompose.core.types import DevicePose, Pose2D, PoseEstimate, ReflectorObservation
from roompose.runtime import workers as W


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(
            _same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, tuple):
        return isinstance(b, tuple) and len(a) == len(b) and all(map(_same, a, b))
    return type(a) is type(b) and bool(a == b)


def _round_trip(body: Any) -> Any:
    env = W.unpack(W.pack(W.Envelope(7, body)))
    assert env.call_id == 7
    return env.body


def _distinct(cls: type[Any], start: int) -> Any:
    """An instance whose every field differs from its default and from the other fields."""
    return cls(*(start + k + 0.5 for k in range(len(dataclasses.fields(cls)))))


def test_frame_request_arrives_field_for_field() -> None:
    refl = tuple(_distinct(ReflectorObservation, 10 * k) for k in range(3))
    wire = W.ScanWire(np.arange(5, dtype=np.float32), -1.5, 0.25, 1234, 1e-4, 0.4, 80.0,
                      np.arange(5, dtype=np.float32) + 9, _distinct(DevicePose, 100), refl)
    window = OdometryWindow((10, 20), ((1.0, -2.0, 0.5), (1.1, -2.0, 0.5)), (1.0, 0.0, 0.0), 50)
    answer = W.ScanAnswer(b"sAN mNPOSGetData 1 2", "A")
    for scan in (wire, answer):
        for odometry in (None, window):
            for bridge in ((), (answer, wire)):
                req = W.Localize("s1", scan, odometry, bridge)
                got = _round_trip(req)
                assert _same(req, got), got
    no_rssi = dataclasses.replace(wire, rssi=None, device_pose=None, reflectors=())
    assert _same(W.Localize("s2", no_rssi), _round_trip(W.Localize("s2", no_rssi)))


def test_frame_reply_arrives_field_for_field() -> None:
    est = PoseEstimate(Pose2D(1.0, 2.0, 0.3), np.diag([1.0, 2.0, 3.0]), "coasting", 0.7, 0.8,
                       99, "a reason", True, np.eye(3) * 4, "other", 5, True,
                       {"compute_ms": 0.2, "rms_m": 0.01})
    reply = W.LocalizeReply(est, 0.003, 0.002, 1234, 0.125, _distinct(DevicePose, 7), True, 0.004, 2)
    got = _round_trip(reply)
    assert _same(reply, got), got
    assert got.estimate.extras is not est.extras
    bare = W.LocalizeReply(PoseEstimate(None, None, "lost"), 0.1, 0.05, 0, 0.0, None, False)
    assert _same(bare, _round_trip(bare))
