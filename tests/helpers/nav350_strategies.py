"""Hypothesis strategies for every NAV-350 message type (random field values in range)."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from roompose import nav350

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFF_FFFF)
i16 = st.integers(-(1 << 15), (1 << 15) - 1)
i32 = st.integers(-(1 << 31), (1 << 31) - 1)
# float32-representable values (a CoLa f32 carries exactly these)
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
name_chars = st.text(
    alphabet="ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_", min_size=1,
    max_size=20,
)
text = st.text(alphabet="ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789.-_ ", max_size=16)


def arrays(max_value: int, max_size: int = 64) -> st.SearchStrategy[np.ndarray]:
    return st.lists(st.integers(0, max_value), max_size=max_size).map(
        lambda v: np.array(v, dtype=np.uint32)
    )


def channel(name: str, max_value: int, *, ts: bool = True) -> st.SearchStrategy[nav350.Channel]:
    return st.builds(
        nav350.Channel,
        st.just(name),
        f32,
        f32,
        i32,
        u16,
        u32 if ts else st.just(0),
        arrays(max_value),
    )


reflector_opt = st.builds(nav350.ReflectorOptData, u16, u16, u8, u16, u16, u32, u16, u16, u16, u16, u16)
reflector = st.builds(
    nav350.Reflector,
    st.none() | st.tuples(i32, i32),
    st.none() | st.tuples(u32, u32),
    st.none() | reflector_opt,
)
landmarks = st.builds(nav350.LandmarkData, u8, st.lists(reflector, max_size=5).map(tuple))


@st.composite
def pose_answer(draw: st.DrawFn) -> nav350.PoseDataAnswer:
    command = draw(st.sampled_from(["mNPOSGetData", "mNLMDGetData"]))
    pose = opt = None
    if command == "mNPOSGetData" and draw(st.booleans()):
        pose = nav350.PoseData(draw(i32), draw(i32), draw(u32))
        if draw(st.booleans()):
            opt = nav350.PoseOptData(draw(u8), draw(u32), draw(i32), draw(u8), draw(u32), draw(u8))
    return nav350.PoseDataAnswer(
        version=draw(u16),
        error_code=draw(u8),
        wait=draw(u8),
        mask=draw(u8),
        pose=pose,
        pose_opt=opt,
        landmarks=draw(st.none() | landmarks),
        dist=draw(st.none() | channel("DIST1", 0xFFFF_FFFF)),
        angl=draw(st.none() | channel("ANGL1", 0xFFFF_FFFF)),
        rssi=draw(st.none() | channel("RSSI1", 0xFFFF)),
        command=command,
    )


scan_data = st.builds(
    nav350.ScanDataTelegram,
    u16, u16, u32, u16, u16, u16, u32, u32, u16, u16, u16, u32, u32,
    st.lists(st.tuples(u32, u16), max_size=2).map(tuple),
    st.lists(channel("DIST1", 0xFFFF, ts=False), max_size=2).map(tuple),
    st.lists(channel("RSSI1", 0xFF, ts=False), max_size=2).map(tuple),
    st.just(b""),
)


def write_variable() -> st.SearchStrategy[nav350.WriteVariableRequest]:
    widths = {"u8": u8, "u16": u16}
    return st.sampled_from(sorted(nav350.VARIABLE_WIDTHS)).flatmap(
        lambda n: st.tuples(*(widths[k] for k in nav350.VARIABLE_WIDTHS[n])).map(
            lambda v, n=n: nav350.WriteVariableRequest(n, v)
        )
    )


messages: dict[str, st.SearchStrategy[nav350.Message]] = {
    "SetAccessModeRequest": st.builds(nav350.SetAccessModeRequest, u8, u32),
    "ChangeStateRequest": st.builds(nav350.ChangeStateRequest, u8),
    "GetPoseDataRequest": st.builds(nav350.GetPoseDataRequest, u8, u8),
    "GetLandmarkDataRequest": st.builds(nav350.GetLandmarkDataRequest, u8, u8),
    "SetPoseRequest": st.builds(nav350.SetPoseRequest, i32, i32, i32),
    "SetSpeedRequest": st.builds(nav350.SetSpeedRequest, i16, i16, i32, u32, u8),
    "WriteVariableRequest": write_variable(),
    "ReadVariableRequest": st.builds(nav350.ReadVariableRequest, name_chars),
    "EventRequest": st.builds(nav350.EventRequest, name_chars, u8),
    "SetAccessModeAnswer": st.builds(nav350.SetAccessModeAnswer, u8),
    "MethodAck": st.builds(nav350.MethodAck, name_chars),
    "ChangeStateAnswer": st.builds(nav350.ChangeStateAnswer, u8, u8),
    "WriteAck": st.builds(nav350.WriteAck, name_chars),
    "EventAck": st.builds(nav350.EventAck, name_chars, u8),
    "SetSpeedAnswer": st.builds(nav350.SetSpeedAnswer, u8),
    "DeviceStateAnswer": st.builds(nav350.DeviceStateAnswer, u8),
    "DeviceIdentAnswer": st.builds(nav350.DeviceIdentAnswer, text, text),
    "ErrorAnswer": st.builds(nav350.ErrorAnswer, u16),
    "PoseDataAnswer": pose_answer(),
    "ScanDataTelegram": scan_data,
}

any_message = st.one_of(*messages.values())
