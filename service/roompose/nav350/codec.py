"""Encoders and decoders for every telegram roompose speaks, in both CoLa dialects.

Each layout is written once against :class:`~roompose.nav350.wire.ArgReader`/``ArgWriter``,
so CoLa A and CoLa B cannot drift apart: the same fields in the same order, only the token
format differs (PROTOCOL.md: "CoLa A has the same tokens in the same order").
"""

from __future__ import annotations

import functools
from collections.abc import Callable

from roompose.errors import DecodeError
from roompose.nav350.framing import Dialect, Telegram, frame
from roompose.nav350.messages import (
    VARIABLE_WIDTHS,
    ChangeStateAnswer,
    ChangeStateRequest,
    Channel,
    DeviceIdentAnswer,
    DeviceStateAnswer,
    ErrorAnswer,
    EventAck,
    EventRequest,
    GetLandmarkDataRequest,
    GetPoseDataRequest,
    LandmarkData,
    Message,
    MethodAck,
    PoseData,
    PoseDataAnswer,
    PoseOptData,
    ReadVariableRequest,
    Reflector,
    ReflectorOptData,
    ScanDataTelegram,
    SetAccessModeAnswer,
    SetAccessModeRequest,
    SetPoseRequest,
    SetSpeedAnswer,
    SetSpeedRequest,
    UnknownTelegram,
    WriteAck,
    WriteVariableRequest,
)
from roompose.nav350.wire import (
    ArgReader,
    ArgWriter,
    BinReader,
    BinWriter,
    Record,
    TokenReader,
    TokenWriter,
)

_REQUEST_CMDS = frozenset({"sMN", "sWN", "sRN", "sEN"})


#: Reflectors one answer may list (the device reports a few dozen at most).
MAX_REFLECTORS = 256

# ------------------------------------------------------------------ pose data layout
def _read_channel(r: ArgReader, kind: str, with_ts: bool, field: str) -> Channel:
    name = r.name5(f"{field} name")
    sf = r.f32(f"{name} scaleFactor")
    so = r.f32(f"{name} scaleOffset")
    start = r.sint("i32", f"{name} startAngle")
    res = r.uint("u16", f"{name} angleRes")
    ts = r.uint("u32", f"{name} timestampStart") if with_ts else 0
    n = r.uint("u16", f"{name} numData")
    data = r.array(kind, n, f"{name} data")
    return Channel(name, sf, so, start, res, ts, data)


def _write_channel(w: ArgWriter, c: Channel, kind: str, with_ts: bool) -> None:
    w.name5(c.name)
    w.f32(c.scale_factor)
    w.f32(c.scale_offset)
    w.sint("i32", c.start_angle)
    w.uint("u16", c.angle_res)
    if with_ts:
        w.uint("u32", c.timestamp_start)
    w.uint("u16", int(c.data.size))
    w.array(kind, c.data)


#: The fields of one reflector, in wire order (after the three validity flags' blocks).
_REFLECTOR_FIELDS = (
    "cartesianValid", "x", "y", "polarValid", "dist", "phi", "optValid", "localID",
    "globalID", "type", "subType", "quality", "timestamp", "size", "hitCount", "meanEcho",
    "startIndex", "endIndex",
)


@functools.cache
def _reflector_field_names(i: int) -> tuple[str, ...]:
    """``reflector {i} {field}`` for every field: the names errors report, built once per
    index (at most MAX_REFLECTORS) instead of 17 f-strings per reflector per frame."""
    return tuple(f"reflector {i} {name}" for name in _REFLECTOR_FIELDS)


#: A reflector's three optional blocks, each read in one call (``ArgReader.record``).
_CARTESIAN = Record(("i32", "i32"))
_POLAR = Record(("u32", "u32"))
_OPT = Record(("u16", "u16", "u8", "u16", "u16", "u32", "u16", "u16", "u16", "u16", "u16"))
#: A reflector with all three blocks (what a NAV-350 in navigation mode sends), its flags
#: included: one call instead of six. Its fields are the three flags' and blocks' in wire
#: order, so the values are the same as reading it block by block.
_FULL = Record(("u16", *_CARTESIAN.kinds, "u16", *_POLAR.kinds, "u16", *_OPT.kinds),
               require=((0, 1), (3, 1), (6, 1)))


def _read_reflector(r: ArgReader, i: int) -> Reflector:
    full = r.try_record(_FULL)
    if full is not None:
        return Reflector((full[1], full[2]), (full[4], full[5]), ReflectorOptData(*full[7:]))
    f = _reflector_field_names(i)
    cart = pol = None
    opt = None
    if r.uint("u16", f[0]):
        x, y = r.record(_CARTESIAN, f[1:3])
        cart = (x, y)
    if r.uint("u16", f[3]):
        dist, phi = r.record(_POLAR, f[4:6])
        pol = (dist, phi)
    if r.uint("u16", f[6]):
        # local_id, global_id, type, subtype, quality, timestamp, size, hit_count,
        # mean_echo, start_index, end_index: ReflectorOptData's fields in wire order
        opt = ReflectorOptData(*r.record(_OPT, f[7:18]))
    return Reflector(cart, pol, opt)


def _write_reflector(w: ArgWriter, refl: Reflector) -> None:
    w.uint("u16", 1 if refl.cartesian else 0)
    if refl.cartesian:
        w.sint("i32", refl.cartesian[0])
        w.sint("i32", refl.cartesian[1])
    w.uint("u16", 1 if refl.polar else 0)
    if refl.polar:
        w.uint("u32", refl.polar[0])
        w.uint("u32", refl.polar[1])
    w.uint("u16", 1 if refl.opt else 0)
    if o := refl.opt:
        w.uint("u16", o.local_id)
        w.uint("u16", o.global_id)
        w.uint("u8", o.type)
        w.uint("u16", o.subtype)
        w.uint("u16", o.quality)
        w.uint("u32", o.timestamp)
        w.uint("u16", o.size)
        w.uint("u16", o.hit_count)
        w.uint("u16", o.mean_echo)
        w.uint("u16", o.start_index)
        w.uint("u16", o.end_index)


def _read_pose_answer(r: ArgReader, command: str) -> PoseDataAnswer:
    version = r.uint("u16", "version")
    error_code = r.uint("u8", "errorCode")
    wait = r.uint("u8", "wait")
    mask = r.uint("u8", "mask")
    pose = pose_opt = None
    # mNLMDGetData (landmark-detection mode) has no pose block, not even its flag.
    if command == "mNPOSGetData" and r.uint("u16", "poseDataValid"):
        pose = PoseData(r.sint("i32", "x"), r.sint("i32", "y"), r.uint("u32", "phi"))
        if r.uint("u16", "optPoseDataValid"):
            pose_opt = PoseOptData(
                output_mode=r.uint("u8", "outputMode"),
                timestamp=r.uint("u32", "timestamp"),
                mean_dev=r.sint("i32", "meanDev"),
                nav_mode=r.uint("u8", "navMode"),
                info_state=r.uint("u32", "infoState"),
                quant_used_reflectors=r.uint("u8", "quantUsedReflectors"),
            )
    landmarks = None
    if r.uint("u16", "landmarkDataValid"):
        filt = r.uint("u8", "landmarkFilter")
        n = r.uint("u16", "numReflectors")
        if n > MAX_REFLECTORS:
            # Each reflector is decoded field by field: 65 535 of them (926 KB) took the event
            # loop for a third of a second. No NAV-350 reports anywhere near this many.
            raise DecodeError(f"numReflectors {n} exceeds {MAX_REFLECTORS}")
        landmarks = LandmarkData(filt, tuple(_read_reflector(r, i) for i in range(n)))
    dist = angl = rssi = None
    nch = r.uint("u16", "scanDataValid")
    if nch > 2:
        raise DecodeError(f"scanDataValid {nch}: at most 2 channels (DIST1, ANGL1)")
    for _ in range(nch):
        ch = _read_channel(r, "u32", True, "scan channel")
        if ch.name == "DIST1" and dist is None:
            dist = ch
        elif ch.name == "ANGL1" and angl is None:
            angl = ch
        else:
            raise DecodeError(f"unexpected scan channel {ch.name!r}")
    if r.uint("u16", "remissionDataValid"):
        rssi = _read_channel(r, "u16", True, "remission channel")
        if not rssi.name.startswith("RSSI"):
            raise DecodeError(f"unexpected remission channel {rssi.name!r}")
    r.finish(f"sAN {command}")
    return PoseDataAnswer(
        version, error_code, wait, mask, pose, pose_opt, landmarks, dist, angl, rssi, command
    )


def _write_pose_answer(w: ArgWriter, m: PoseDataAnswer) -> None:
    w.uint("u16", m.version)
    w.uint("u8", m.error_code)
    w.uint("u8", m.wait)
    w.uint("u8", m.mask)
    if m.command == "mNPOSGetData":
        w.uint("u16", 1 if m.pose else 0)
        if m.pose:
            w.sint("i32", m.pose.x)
            w.sint("i32", m.pose.y)
            w.uint("u32", m.pose.phi)
            w.uint("u16", 1 if m.pose_opt else 0)
            if o := m.pose_opt:
                w.uint("u8", o.output_mode)
                w.uint("u32", o.timestamp)
                w.sint("i32", o.mean_dev)
                w.uint("u8", o.nav_mode)
                w.uint("u32", o.info_state)
                w.uint("u8", o.quant_used_reflectors)
    w.uint("u16", 1 if m.landmarks else 0)
    if lm := m.landmarks:
        w.uint("u8", lm.landmark_filter)
        w.uint("u16", len(lm.reflectors))
        for refl in lm.reflectors:
            _write_reflector(w, refl)
    chans = [c for c in (m.dist, m.angl) if c is not None]
    w.uint("u16", len(chans))
    for c in chans:
        _write_channel(w, c, "u32", True)
    w.uint("u16", 1 if m.rssi else 0)
    if m.rssi:
        _write_channel(w, m.rssi, "u16", True)


# ----------------------------------------------------------------- LMDscandata layout
def _read_u8_pair(r: ArgReader, field: str) -> int:
    # Status words are two bytes on the wire: two tokens in CoLa A, two bytes in CoLa B.
    return (r.uint("u8", f"{field} high") << 8) | r.uint("u8", f"{field} low")


def _write_u8_pair(w: ArgWriter, v: int) -> None:
    w.uint("u8", (v >> 8) & 0xFF)
    w.uint("u8", v & 0xFF)


def _read_lmd(r: ArgReader) -> ScanDataTelegram:
    version = r.uint("u16", "version")
    devno = r.uint("u16", "device number")
    serial = r.uint("u32", "serial number")
    status = _read_u8_pair(r, "device status")
    tcount = r.uint("u16", "telegram counter")
    scount = r.uint("u16", "scan counter")
    t_start = r.uint("u32", "time since start")
    t_tx = r.uint("u32", "time of transmission")
    inp = _read_u8_pair(r, "input status")
    out = _read_u8_pair(r, "output status")
    reserved = _read_u8_pair(r, "reserved")
    sfreq = r.uint("u32", "scan frequency")
    mfreq = r.uint("u32", "measurement frequency")
    nenc = r.uint("u16", "encoder count")
    enc = tuple(
        (r.uint("u32", f"encoder {i} position"), r.uint("u16", f"encoder {i} speed"))
        for i in range(nenc)
    )
    n16 = r.uint("u16", "16-bit channel count")
    ch16 = tuple(_read_channel(r, "u16", False, "16-bit channel") for _ in range(n16))
    n8 = r.uint("u16", "8-bit channel count")
    ch8 = tuple(_read_channel(r, "u8", False, "8-bit channel") for _ in range(n8))
    tail = r.rest()
    return ScanDataTelegram(
        version, devno, serial, status, tcount, scount, t_start, t_tx, inp, out, reserved,
        sfreq, mfreq, enc, ch16, ch8, tail,
    )


def _write_lmd(w: ArgWriter, m: ScanDataTelegram) -> None:
    w.uint("u16", m.version)
    w.uint("u16", m.device_number)
    w.uint("u32", m.serial_number)
    _write_u8_pair(w, m.device_status)
    w.uint("u16", m.telegram_counter)
    w.uint("u16", m.scan_counter)
    w.uint("u32", m.time_since_start_us)
    w.uint("u32", m.time_of_transmission_us)
    _write_u8_pair(w, m.input_status)
    _write_u8_pair(w, m.output_status)
    _write_u8_pair(w, m.reserved)
    w.uint("u32", m.scan_frequency)
    w.uint("u32", m.measurement_frequency)
    w.uint("u16", len(m.encoders))
    for pos, speed in m.encoders:
        w.uint("u32", pos)
        w.uint("u16", speed)
    w.uint("u16", len(m.channels16))
    for c in m.channels16:
        _write_channel(w, c, "u16", False)
    w.uint("u16", len(m.channels8))
    for c in m.channels8:
        _write_channel(w, c, "u8", False)
    w.raw(m.tail)


# ----------------------------------------------------------------------- dispatch
def _args_writer(msg: Message, dialect: Dialect) -> ArgWriter:
    if dialect == "B":
        return BinWriter()
    return TokenWriter(decimal_signed=msg_cmd(msg) in _REQUEST_CMDS)


def msg_cmd(msg: Message) -> str:
    return msg.cmd if isinstance(msg, UnknownTelegram) else msg.CMD


def msg_name(msg: Message) -> str:
    """The telegram's name (``sFA`` has none: empty string)."""
    if isinstance(msg, ErrorAnswer):
        return ""
    if isinstance(msg, PoseDataAnswer):
        return msg.command
    if isinstance(
        msg, UnknownTelegram | WriteVariableRequest | ReadVariableRequest | EventRequest
        | MethodAck | WriteAck | EventAck
    ):
        return msg.name
    return str(msg.NAME)


def _write_args(w: ArgWriter, msg: Message) -> None:
    match msg:
        case SetAccessModeRequest(level=lv, password=pw):
            w.uint("u8", lv)
            w.uint("u32", pw)
        case ChangeStateRequest(mode=mode):
            w.uint("u8", mode)
        case GetPoseDataRequest(wait=wt, mask=mk) | GetLandmarkDataRequest(wait=wt, mask=mk):
            w.uint("u8", wt)
            w.uint("u8", mk)
        case SetPoseRequest(x=x, y=y, phi=phi):
            w.sint("i32", x)
            w.sint("i32", y)
            w.sint("i32", phi)
        case SetSpeedRequest():
            w.sint("i16", msg.vx)
            w.sint("i16", msg.vy)
            w.sint("i32", msg.omega)
            w.uint("u32", msg.timestamp)
            w.uint("u8", msg.coord_base)
        case WriteVariableRequest(name=name, values=values):
            kinds = VARIABLE_WIDTHS.get(name)
            if kinds is None:
                raise ValueError(f"no argument layout for variable {name!r}")
            if len(kinds) != len(values):
                raise ValueError(f"{name} takes {len(kinds)} values, got {len(values)}")
            for k, v in zip(kinds, values, strict=True):
                w.uint(k, v)
        case EventRequest(enable=en) | EventAck(enable=en):
            w.uint("u8", en)
        case SetAccessModeAnswer(success=ok):
            w.uint("u8", ok)
        case ChangeStateAnswer(error_code=ec, mode=mode):
            w.uint("u8", ec)
            w.uint("u8", mode)
        case SetSpeedAnswer(error_code=ec):
            w.uint("u8", ec)
        case DeviceStateAnswer(state=st):
            w.uint("u8", st)
        case DeviceIdentAnswer(device=dev, version=ver):
            w.string(dev)
            w.string(ver)
        case ErrorAnswer(code=code):
            w.uint("u16", code)
        case PoseDataAnswer():
            _write_pose_answer(w, msg)
        case ScanDataTelegram():
            _write_lmd(w, msg)
        case UnknownTelegram(args=args):
            w.raw(args)
        case _:
            pass  # ReadVariableRequest, MethodAck, WriteAck: no arguments


def encode_payload(msg: Message, dialect: Dialect) -> bytes:
    """The telegram payload (no STX/ETX, no CoLa B header or checksum)."""
    cmd = msg_cmd(msg).encode("ascii")
    w = _args_writer(msg, dialect)
    _write_args(w, msg)
    args = w.getvalue()
    if isinstance(msg, ErrorAnswer):
        # Real devices send 'sFA' + u16 in CoLa B (no separator) and 'sFA <hex>' in CoLa A.
        return cmd + (b" " + args if dialect == "A" else args)
    head = cmd + b" " + msg_name(msg).encode("ascii")
    if args:
        return head + b" " + args
    if dialect == "B" and isinstance(msg, WriteAck):
        return head + b" "  # as a real device sends it ('sWA EIHstCola ')
    return head


def encode(msg: Message, dialect: Dialect) -> bytes:
    """The complete frame of ``msg``: STX…ETX for CoLa A, header + checksum for CoLa B."""
    return frame(encode_payload(msg, dialect), dialect)


def split_header(payload: bytes, dialect: Dialect) -> tuple[str, str, bytes]:
    """``(command type, name, raw argument bytes)`` of a telegram payload."""
    if len(payload) < 3:
        raise DecodeError(f"telegram too short for a command type ({len(payload)} bytes)")
    try:
        cmd = payload[:3].decode("ascii")
    except UnicodeDecodeError:
        raise DecodeError(f"bad command type {payload[:3]!r}") from None
    if not (cmd[0] == "s" and cmd[1:].isalpha()):
        raise DecodeError(f"bad command type {cmd!r}")
    if cmd == "sFA":
        rest = payload[3:]
        if rest[:1] == b" " and (dialect == "A" or len(rest) == 3):
            rest = rest[1:]
        return cmd, "", rest
    if payload[3:4] != b" ":
        raise DecodeError(f"missing space after command type {cmd!r}")
    j = payload.find(b" ", 4)
    name_b = payload[4:] if j < 0 else payload[4:j]
    args = b"" if j < 0 else payload[j + 1 :]
    if not name_b:
        raise DecodeError(f"missing name after {cmd!r}")
    try:
        name = name_b.decode("ascii")
    except UnicodeDecodeError:
        raise DecodeError(f"bad telegram name {name_b!r}") from None
    if not name.isprintable():
        raise DecodeError(f"bad telegram name {name_b!r}")
    return cmd, name, args


_Decoder = Callable[[ArgReader, str], Message]


def _fixed(r: ArgReader, what: str, msg: Message) -> Message:
    r.finish(what)
    return msg


def _dec_write_var(r: ArgReader, name: str) -> Message:
    kinds = VARIABLE_WIDTHS.get(name)
    if kinds is None:
        return UnknownTelegram("sWN", name, r.rest())
    vals = tuple(r.uint(k, f"{name} value {i}") for i, k in enumerate(kinds))
    return _fixed(r, f"sWN {name}", WriteVariableRequest(name, vals))


_BY_NAME: dict[tuple[str, str], _Decoder] = {
    ("sMN", "SetAccessMode"): lambda r, n: _fixed(
        r, "sMN SetAccessMode",
        SetAccessModeRequest(r.uint("u8", "level"), r.uint("u32", "password")),
    ),
    ("sMN", "mNEVAChangeState"): lambda r, n: _fixed(
        r, "sMN mNEVAChangeState", ChangeStateRequest(r.uint("u8", "mode"))
    ),
    ("sMN", "mNPOSGetData"): lambda r, n: _fixed(
        r, "sMN mNPOSGetData", GetPoseDataRequest(r.uint("u8", "wait"), r.uint("u8", "mask"))
    ),
    ("sMN", "mNLMDGetData"): lambda r, n: _fixed(
        r, "sMN mNLMDGetData",
        GetLandmarkDataRequest(r.uint("u8", "wait"), r.uint("u8", "mask")),
    ),
    ("sMN", "mNPOSSetPose"): lambda r, n: _fixed(
        r, "sMN mNPOSSetPose",
        SetPoseRequest(r.sint("i32", "x"), r.sint("i32", "y"), r.sint("i32", "phi")),
    ),
    ("sMN", "mNPOSSetSpeed"): lambda r, n: _fixed(
        r, "sMN mNPOSSetSpeed",
        SetSpeedRequest(
            r.sint("i16", "vx"), r.sint("i16", "vy"), r.sint("i32", "omega"),
            r.uint("u32", "timestamp"), r.uint("u8", "coordBase"),
        ),
    ),
    ("sAN", "SetAccessMode"): lambda r, n: _fixed(
        r, "sAN SetAccessMode", SetAccessModeAnswer(r.uint("u8", "success"))
    ),
    ("sAN", "mNEVAChangeState"): lambda r, n: _fixed(
        r, "sAN mNEVAChangeState",
        ChangeStateAnswer(r.uint("u8", "errorCode"), r.uint("u8", "mode")),
    ),
    ("sAN", "mNPOSSetSpeed"): lambda r, n: _fixed(
        r, "sAN mNPOSSetSpeed", SetSpeedAnswer(r.uint("u8", "errorCode"))
    ),
    ("sAN", "mNPOSGetData"): _read_pose_answer,
    ("sAN", "mNLMDGetData"): _read_pose_answer,
    ("sRA", "SCdevicestate"): lambda r, n: _fixed(
        r, "sRA SCdevicestate", DeviceStateAnswer(r.uint("u8", "state"))
    ),
    ("sRA", "DeviceIdent"): lambda r, n: _fixed(
        r, "sRA DeviceIdent", DeviceIdentAnswer(r.string("device name"), r.string("version"))
    ),
    ("sSN", "LMDscandata"): lambda r, n: _read_lmd(r),
}

_BY_CMD: dict[str, _Decoder] = {
    "sWN": _dec_write_var,
    "sRN": lambda r, n: ReadVariableRequest(n),
    "sMA": lambda r, n: MethodAck(n),
    "sWA": lambda r, n: WriteAck(n),
    "sEN": lambda r, n: _fixed(r, f"sEN {n}", EventRequest(n, r.uint("u8", "enable"))),
    "sEA": lambda r, n: _fixed(r, f"sEA {n}", EventAck(n, r.uint("u8", "enable"))),
}


def decode_payload(payload: bytes, dialect: Dialect) -> Message:
    """Decode one telegram payload; raises :class:`DecodeError` with the offending field."""
    if not payload:
        raise DecodeError("empty telegram")
    cmd, name, args = split_header(payload, dialect)
    r: ArgReader = TokenReader(args) if dialect == "A" else BinReader(args)
    if cmd == "sFA":
        code = r.uint("u16", "sFA code")
        r.finish("sFA")
        return ErrorAnswer(code)
    fn = _BY_NAME.get((cmd, name)) or _BY_CMD.get(cmd)
    if fn is None:
        return UnknownTelegram(cmd, name, args)
    return fn(r, name)


def decode(telegram: Telegram) -> Message:
    """Decode a framed telegram into its typed message."""
    return decode_payload(telegram.payload, telegram.dialect)


def pose_answer_error_code(payload: bytes, dialect: Dialect) -> int:
    """The errorCode of an ``sAN mNPOSGetData``/``mNLMDGetData`` payload, read without
    decoding the rest (a session that leaves the decode to a worker process needs no more);
    :class:`DecodeError` when the payload is not such an answer or too short for it."""
    cmd, name, args = split_header(payload, dialect)
    if cmd != "sAN" or name not in ("mNPOSGetData", "mNLMDGetData"):
        raise DecodeError(f"not a pose answer: {cmd} {name}")
    r: ArgReader = TokenReader(args) if dialect == "A" else BinReader(args)
    r.uint("u16", "version")
    return r.uint("u8", "errorCode")


def has_scan_channel(payload: bytes) -> bool:
    """Whether a pose answer's payload seems to carry the DIST1 channel (both dialects name
    it in ASCII). Only a hint, for not polling a device without scan data in a tight loop: a
    binary field could hold the same five bytes, and only the decode says what is there."""
    return b"DIST1" in payload


def is_pose_answer_payload(payload: bytes) -> bool:
    """True for the payload of an ``sAN mNPOSGetData``/``mNLMDGetData`` (decoded or not)."""
    return payload.startswith((b"sAN mNPOSGetData", b"sAN mNLMDGetData"))


__all__ = [
    "decode",
    "decode_payload",
    "encode",
    "encode_payload",
    "has_scan_channel",
    "is_pose_answer_payload",
    "msg_cmd",
    "msg_name",
    "pose_answer_error_code",
    "split_header",
]
