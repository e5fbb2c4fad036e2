"""Typed NAV-350 telegrams (requests and answers), in device units (mm, mdeg, ms).

Conversion to SI happens only in :mod:`roompose.nav350.scan` (``to_scan``). Array channels
hold numpy arrays; dataclass equality compares them element-wise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

#: Operating modes of ``mNEVAChangeState``.
MODE_POWER_DOWN = 0
MODE_STANDBY = 1
MODE_MAPPING = 2
MODE_LANDMARK = 3
MODE_NAVIGATION = 4

#: ``mNPOSGetData`` / ``mNLMDGetData`` errorCode meanings.
ERROR_CODES: dict[int, str] = {
    0: "no error",
    1: "wrong operating mode",
    2: "asynchronous method terminated",
    3: "invalid data",
    4: "no position available",
    5: "timeout",
    6: "method already active",
    7: "general error",
}

#: ``sFA`` codes.
SFA_CODES: dict[int, str] = {
    1: "access denied",
    2: "unknown method",
    3: "unknown variable",
    4: "value out of range",
    5: "invalid data",
    0x0D: "server busy",
}

PASSWORD_AUTHORIZED_CLIENT = 0xF4724744
PASSWORD_SERVICE = 0x81BE23AA


def _arrays_equal(a: NDArray[np.generic] | None, b: NDArray[np.generic] | None) -> bool:
    if a is None or b is None:
        return a is b
    return a.shape == b.shape and bool(np.array_equal(a, b))


# --------------------------------------------------------------------------- requests
@dataclass(frozen=True, slots=True)
class SetAccessModeRequest:
    """``sMN SetAccessMode <level> <password hash>``."""

    level: int = 3
    password: int = PASSWORD_AUTHORIZED_CLIENT
    CMD: ClassVar[str] = "sMN"
    NAME: ClassVar[str] = "SetAccessMode"


@dataclass(frozen=True, slots=True)
class ChangeStateRequest:
    """``sMN mNEVAChangeState <mode>``."""

    mode: int
    CMD: ClassVar[str] = "sMN"
    NAME: ClassVar[str] = "mNEVAChangeState"


@dataclass(frozen=True, slots=True)
class GetPoseDataRequest:
    """``sMN mNPOSGetData <wait> <mask>`` (navigation mode)."""

    wait: int = 1
    mask: int = 2
    CMD: ClassVar[str] = "sMN"
    NAME: ClassVar[str] = "mNPOSGetData"


@dataclass(frozen=True, slots=True)
class GetLandmarkDataRequest:
    """``sMN mNLMDGetData <wait> <mask>`` (landmark-detection mode, no device pose)."""

    wait: int = 1
    mask: int = 2
    CMD: ClassVar[str] = "sMN"
    NAME: ClassVar[str] = "mNLMDGetData"


@dataclass(frozen=True, slots=True)
class SetPoseRequest:
    """``sMN mNPOSSetPose <x mm> <y mm> <phi mdeg>``."""

    x: int
    y: int
    phi: int
    CMD: ClassVar[str] = "sMN"
    NAME: ClassVar[str] = "mNPOSSetPose"


@dataclass(frozen=True, slots=True)
class SetSpeedRequest:
    """``sMN mNPOSSetSpeed <vx mm/s> <vy mm/s> <omega mdeg/s> <ts ms> <coordBase>``."""

    vx: int
    vy: int
    omega: int
    timestamp: int
    coord_base: int = 0
    CMD: ClassVar[str] = "sMN"
    NAME: ClassVar[str] = "mNPOSSetSpeed"

    #: Widest values of the CoLa B argument types (i16 speeds, i32 omega).
    SPEED_LIMIT_MM_S: ClassVar[int] = 32767
    OMEGA_LIMIT_MDEG_S: ClassVar[int] = 2**31 - 1


#: ``mNPOSSetSpeed`` coordBase: 0 = speeds in the vehicle frame, 1 = in the world frame.
COORD_BASE_VEHICLE = 0
COORD_BASE_WORLD = 1


#: Argument widths of the variables roompose writes (SICK driver; all unsigned).
VARIABLE_WIDTHS: dict[str, tuple[str, ...]] = {
    "NEVACurrLayer": ("u16",),
    "NLMDLandmarkDataFormat": ("u8", "u8", "u8"),
    "NAVScanDataFormat": ("u8", "u8"),
    "NPOSPoseDataFormat": ("u8", "u8"),
    "EIHstCola": ("u8",),
    "NLMDReflSize": ("u16",),
}


@dataclass(frozen=True, slots=True)
class WriteVariableRequest:
    """``sWN <name> <values…>`` for a variable listed in :data:`VARIABLE_WIDTHS`."""

    name: str
    values: tuple[int, ...]
    CMD: ClassVar[str] = "sWN"


@dataclass(frozen=True, slots=True)
class ReadVariableRequest:
    """``sRN <name>`` (e.g. ``SCdevicestate``, ``DeviceIdent``)."""

    name: str
    CMD: ClassVar[str] = "sRN"


@dataclass(frozen=True, slots=True)
class EventRequest:
    """``sEN <name> <0|1>`` (e.g. ``LMDscandata`` on other SICK scanners)."""

    name: str
    enable: int
    CMD: ClassVar[str] = "sEN"


# ---------------------------------------------------------------------------- answers
@dataclass(frozen=True, slots=True)
class SetAccessModeAnswer:
    """``sAN SetAccessMode <success>`` (1 = logged in)."""

    success: int
    CMD: ClassVar[str] = "sAN"
    NAME: ClassVar[str] = "SetAccessMode"


@dataclass(frozen=True, slots=True)
class MethodAck:
    """``sMA <name>``: the device accepted an asynchronous method; the ``sAN`` follows."""

    name: str
    CMD: ClassVar[str] = "sMA"


@dataclass(frozen=True, slots=True)
class ChangeStateAnswer:
    """``sAN mNEVAChangeState <errorCode> <mode>``."""

    error_code: int
    mode: int
    CMD: ClassVar[str] = "sAN"
    NAME: ClassVar[str] = "mNEVAChangeState"


@dataclass(frozen=True, slots=True)
class SetSpeedAnswer:
    """``sAN mNPOSSetSpeed <errorCode>`` (0 = accepted; the ``ERROR_CODES`` meanings)."""

    error_code: int
    CMD: ClassVar[str] = "sAN"
    NAME: ClassVar[str] = "mNPOSSetSpeed"


@dataclass(frozen=True, slots=True)
class WriteAck:
    """``sWA <name>``."""

    name: str
    CMD: ClassVar[str] = "sWA"


@dataclass(frozen=True, slots=True)
class EventAck:
    """``sEA <name> <0|1>``."""

    name: str
    enable: int
    CMD: ClassVar[str] = "sEA"


@dataclass(frozen=True, slots=True)
class DeviceStateAnswer:
    """``sRA SCdevicestate <state>`` (0 busy, 1 ready, 2 error)."""

    state: int
    CMD: ClassVar[str] = "sRA"
    NAME: ClassVar[str] = "SCdevicestate"


@dataclass(frozen=True, slots=True)
class DeviceIdentAnswer:
    """``sRA DeviceIdent <len> <name> <len> <version>``."""

    device: str
    version: str
    CMD: ClassVar[str] = "sRA"
    NAME: ClassVar[str] = "DeviceIdent"


@dataclass(frozen=True, slots=True)
class ErrorAnswer:
    """``sFA <code>``: the device rejected the request (CoLa A hex token, CoLa B u16)."""

    code: int
    CMD: ClassVar[str] = "sFA"

    @property
    def meaning(self) -> str:
        return SFA_CODES.get(self.code, "unknown error")


@dataclass(frozen=True, slots=True)
class UnknownTelegram:
    """Any telegram the codec has no layout for; ``args`` are the raw argument bytes."""

    cmd: str
    name: str
    args: bytes = b""


# ---------------------------------------------------------- mNPOSGetData building blocks
@dataclass(frozen=True, slots=True)
class PoseData:
    """The device's pose: x, y in mm (int32), phi in mdeg (0…360000)."""

    x: int
    y: int
    phi: int


@dataclass(frozen=True, slots=True)
class PoseOptData:
    """The optional pose block."""

    output_mode: int  # 0 instant, 1 extrapolated
    timestamp: int  # ms
    mean_dev: int  # mm
    nav_mode: int  # 0 initial, 1 continuous, 2 virtual, 3 stopped, 4 invalid, 5 external
    info_state: int
    quant_used_reflectors: int


@dataclass(frozen=True, slots=True)
class ReflectorOptData:
    local_id: int
    global_id: int
    type: int
    subtype: int
    quality: int
    timestamp: int
    size: int  # mm
    hit_count: int
    mean_echo: int
    start_index: int
    end_index: int


@dataclass(frozen=True, slots=True)
class Reflector:
    """One detected reflector; each block is optional on the wire."""

    cartesian: tuple[int, int] | None = None  # x, y mm (int32)
    polar: tuple[int, int] | None = None  # dist mm (uint32), phi mdeg (uint32)
    opt: ReflectorOptData | None = None


@dataclass(frozen=True, slots=True)
class LandmarkData:
    landmark_filter: int
    reflectors: tuple[Reflector, ...] = ()


@dataclass(frozen=True, slots=True, eq=False)
class Channel:
    """One scan channel (``DIST1``, ``ANGL1``, ``RSSI1`` …) with its header, device units."""

    name: str
    scale_factor: float
    scale_offset: float
    start_angle: int  # mdeg (NAV) / 1e-4 deg (LMD)
    angle_res: int  # mdeg (NAV) / 1e-4 deg (LMD)
    timestamp_start: int  # ms (NAV); unused (0) for LMD channels
    data: NDArray[np.uint32] = field(repr=False)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Channel):
            return NotImplemented
        return (
            self.name == other.name
            and _f32_eq(self.scale_factor, other.scale_factor)
            and _f32_eq(self.scale_offset, other.scale_offset)
            and self.start_angle == other.start_angle
            and self.angle_res == other.angle_res
            and self.timestamp_start == other.timestamp_start
            and _arrays_equal(self.data, other.data)
        )

    def __hash__(self) -> int:
        return hash((self.name, self.start_angle, self.angle_res, self.data.size))


def _f32_eq(a: float, b: float) -> bool:
    # NaN scale factors survive a round trip as NaN; compare them bit-wise.
    return bool(np.float32(a).tobytes() == np.float32(b).tobytes())


@dataclass(frozen=True, slots=True)
class PoseDataAnswer:
    """``sAN mNPOSGetData`` (``command`` = ``mNPOSGetData``) or ``sAN mNLMDGetData``.

    ``mNLMDGetData`` answers carry no pose block at all (not even its presence flag).
    ``dist``/``angl``/``rssi`` are the ``DIST1``/``ANGL1``/``RSSI1`` channels (``data`` as
    uint32 numpy arrays; RSSI values are u16 on the wire).
    """

    version: int = 1
    error_code: int = 0
    wait: int = 1
    mask: int = 2
    pose: PoseData | None = None
    pose_opt: PoseOptData | None = None
    landmarks: LandmarkData | None = None
    dist: Channel | None = None
    angl: Channel | None = None
    rssi: Channel | None = None
    command: str = "mNPOSGetData"
    CMD: ClassVar[str] = "sAN"

    @property
    def NAME(self) -> str:
        return self.command


@dataclass(frozen=True, slots=True)
class ScanDataTelegram:
    """``sSN LMDscandata`` (LMS1xx/TiM/… streaming scan telegram), device units.

    ``tail`` keeps the optional trailing blocks (position, name, comment, time, event)
    unparsed, so a telegram re-encodes byte for byte.
    """

    version: int
    device_number: int
    serial_number: int
    device_status: int  # two status bytes as one u16
    telegram_counter: int
    scan_counter: int
    time_since_start_us: int
    time_of_transmission_us: int
    input_status: int
    output_status: int
    reserved: int
    scan_frequency: int  # 1/100 Hz
    measurement_frequency: int  # 100 Hz
    encoders: tuple[tuple[int, int], ...] = ()  # (position, speed)
    channels16: tuple[Channel, ...] = ()
    channels8: tuple[Channel, ...] = ()
    tail: bytes = b""
    CMD: ClassVar[str] = "sSN"
    NAME: ClassVar[str] = "LMDscandata"


Request = (
    SetAccessModeRequest
    | ChangeStateRequest
    | GetPoseDataRequest
    | GetLandmarkDataRequest
    | SetPoseRequest
    | SetSpeedRequest
    | WriteVariableRequest
    | ReadVariableRequest
    | EventRequest
)
Answer = (
    SetAccessModeAnswer
    | MethodAck
    | ChangeStateAnswer
    | SetSpeedAnswer
    | WriteAck
    | EventAck
    | DeviceStateAnswer
    | DeviceIdentAnswer
    | ErrorAnswer
    | PoseDataAnswer
    | ScanDataTelegram
)
Message = Request | Answer | UnknownTelegram
