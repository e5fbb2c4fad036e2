"""NAV-350 codec: round trips, real-device bytes, the malformed-input table, SI conversion."""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tests.helpers.nav350_strategies import messages, pose_answer

from roompose import nav350
from roompose.errors import DecodeError, FramingError

DIALECTS = ("A", "B")


# ------------------------------------------------------------------ round trips
@pytest.mark.parametrize("dialect", DIALECTS)
@pytest.mark.parametrize("kind", sorted(messages))
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_round_trip_every_message_type(kind: str, dialect: str, data: st.DataObject) -> None:
    msg = data.draw(messages[kind])
    raw = nav350.encode(msg, dialect)
    tel = nav350.frame_one(raw)
    assert tel.dialect == dialect
    back = nav350.decode(tel)
    assert type(back) is type(msg)
    assert back == msg
    assert nav350.encode(back, dialect) == raw


@settings(max_examples=30, deadline=None)
@given(pose_answer())
def test_pose_answer_cross_dialect(ans: nav350.PoseDataAnswer) -> None:
    # Same fields in the same order: A → message → B → message is the identity.
    a = nav350.decode(nav350.frame_one(nav350.encode(ans, "A")))
    b = nav350.decode(nav350.frame_one(nav350.encode(a, "B")))
    assert b == ans


@settings(max_examples=40, deadline=None)
@given(pose_answer(), st.sampled_from(["A", "B"]))
def test_the_session_reads_an_answers_error_code_and_scan_without_decoding_it(
    ans: nav350.PoseDataAnswer, dialect: str
) -> None:
    """What a session that leaves the decode to a worker reads off the telegram must be what
    the decode says: the errorCode, whether a range channel is there, and the same scan."""
    payload = nav350.frame_one(nav350.encode(ans, dialect)).payload  # type: ignore[arg-type]
    assert nav350.pose_answer_error_code(payload, dialect) == ans.error_code  # type: ignore[arg-type]
    assert nav350.has_scan_channel(payload) == (ans.dist is not None)
    try:
        want = nav350.to_scan(ans)
    except DecodeError as exc:  # no range channel, or an empty one: the same refusal
        with pytest.raises(DecodeError, match=re.escape(str(exc))):
            nav350.decode_scan(payload, dialect)  # type: ignore[arg-type]
        return
    got = nav350.decode_scan(payload, dialect)  # type: ignore[arg-type]
    assert got.stamp_ms == want.stamp_ms and got.device_pose == want.device_pose
    np.testing.assert_array_equal(got.ranges, want.ranges)


@pytest.mark.parametrize("dialect", ["A", "B"])
def test_an_error_code_is_read_only_off_a_pose_answer(dialect: str) -> None:
    other = nav350.encode_payload(nav350.SetAccessModeAnswer(1), dialect)  # type: ignore[arg-type]
    with pytest.raises(DecodeError, match="not a pose answer: sAN SetAccessMode"):
        nav350.pose_answer_error_code(other, dialect)  # type: ignore[arg-type]
    # A cut answer names the field it misses, as the full decode does (the session logs it).
    cuts = ([(b"sAN mNPOSGetData", "missing token for version"),
             (b"sAN mNPOSGetData 1", "missing token for errorCode")] if dialect == "A" else
            [(b"sAN mNPOSGetData \x00", "telegram too short for version: need 2 bytes at offset 0, 1 left"),
             (b"sAN mNPOSGetData \x00\x01", "telegram too short for errorCode: need 1 bytes at offset 2, 0 left")])
    for short, error in cuts:
        with pytest.raises(DecodeError) as ei:
            nav350.pose_answer_error_code(short, dialect)  # type: ignore[arg-type]
        assert str(ei.value) == error


# ------------------------------------------------------------- real device bytes
REAL_LOG_PAIRS = [
    (nav350.WriteVariableRequest("NEVACurrLayer", (0,)), 20, 0x03),
    (nav350.WriteVariableRequest("NLMDLandmarkDataFormat", (0, 1, 1)), 30, 0x40),
    (nav350.WriteVariableRequest("NAVScanDataFormat", (1, 1)), 24, 0x1F),
    (nav350.WriteVariableRequest("NPOSPoseDataFormat", (1, 1)), 25, 0x52),
    (nav350.SetAccessModeRequest(3, 0xF4724744), 23, 0xB3),
    (nav350.WriteVariableRequest("EIHstCola", (1,)), 15, 0x09),
]


def _log_pairs(shared_dir: Path) -> dict[str, tuple[int, int]]:
    text = (shared_dir / "nav350" / "real-device-log-excerpts.txt").read_text()
    pairs = {}
    for m in re.finditer(r"<Len=(\d+)>(s[A-Z]{2} \w+)[^\n]*?CRC:<0x([0-9a-fA-F]{2})>", text):
        pairs[m.group(2)] = (int(m.group(1)), int(m.group(3), 16))
    return pairs


@pytest.mark.parametrize(("msg", "length", "crc"), REAL_LOG_PAIRS)
def test_real_device_len_crc(shared_dir: Path, msg: nav350.Message, length: int, crc: int) -> None:
    pairs = _log_pairs(shared_dir)
    key = f"{nav350.msg_cmd(msg)} {nav350.msg_name(msg)}"
    assert pairs[key] == (length, crc)  # the table above is what the log says
    raw = nav350.encode(msg, "B")
    assert raw[:4] == b"\x02\x02\x02\x02"
    assert int.from_bytes(raw[4:8], "big") == length
    assert raw[-1] == crc


def test_real_device_answers_decode() -> None:
    # Verbatim answers from the real-device log (issues #20/#131/#229).
    assert nav350.decode_payload(b"sAN SetAccessMode \x01", "B") == nav350.SetAccessModeAnswer(1)
    assert nav350.decode_payload(b"sFA\x00\x01", "B") == nav350.ErrorAnswer(1)
    assert nav350.decode_payload(b"sFA 1", "A") == nav350.ErrorAnswer(1)
    assert nav350.decode_payload(b"sWA NEVACurrLayer ", "B") == nav350.WriteAck("NEVACurrLayer")


def _lms_payloads(shared_dir: Path) -> list[bytes]:
    doc = json.loads((shared_dir / "data/sick/20210302_lms111.pcapng.json").read_text())
    return [
        bytes.fromhex(p["_source"]["layers"]["tcp"]["tcp.payload"].replace(":", ""))
        for p in doc
    ]


def test_lms111_capture_decodes(shared_dir: Path) -> None:
    framer = nav350.Framer()
    scans = []
    kinds: dict[str, int] = {}
    for payload in _lms_payloads(shared_dir):
        for tel in framer.feed(payload):
            msg = nav350.decode(tel)
            kinds[type(msg).__name__] = kinds.get(type(msg).__name__, 0) + 1
            # Every real telegram (requests, acks, answers, scans) re-encodes byte for byte.
            assert nav350.encode(msg, "B") == tel.raw
            if isinstance(msg, nav350.ScanDataTelegram):
                scans.append(nav350.to_scan(msg))
    assert framer.dialect == "B"
    assert framer.skipped_bytes == 0 and framer.bad_checksum == 0
    assert framer.buffered == 0
    assert len(scans) == kinds["ScanDataTelegram"] >= 170
    for typed in ("SetAccessModeRequest", "SetAccessModeAnswer", "WriteAck", "EventAck",
                  "DeviceStateAnswer", "ReadVariableRequest", "EventRequest"):
        assert kinds.get(typed, 0) >= 1, typed
    assert all(s.n == 541 for s in scans)
    s = scans[0]
    assert s.angle_start == pytest.approx(math.radians(-45.0))
    assert s.angle_step == pytest.approx(math.radians(0.5))
    # 50 Hz, 0.5°: one beam every 1/50 s × 0.5/360
    assert s.time_increment == pytest.approx(0.02 * 0.5 / 360)
    finite = s.ranges[np.isfinite(s.ranges)]
    assert finite.size > 400 and finite.min() > 0.0 and finite.max() < 30.0
    stamps = [x.stamp_ms for x in scans]
    # (the capture holds a few TCP retransmissions: equal stamps, never backwards)
    assert all(b >= a for a, b in itertools.pairwise(stamps))


def test_lms111_capture_split_into_bytes_matches(shared_dir: Path) -> None:
    stream = b"".join(_lms_payloads(shared_dir))
    whole = nav350.Framer().feed(stream)
    rng = np.random.default_rng(3)
    cuts = np.sort(rng.choice(len(stream), 400, replace=False))
    f = nav350.Framer()
    parts: list[nav350.Telegram] = []
    for chunk in np.split(np.frombuffer(stream, np.uint8), cuts):
        parts.extend(f.feed(chunk.tobytes()))
    assert [t.raw for t in parts] == [t.raw for t in whole]


# ----------------------------------------------------------- PROTOCOL.md example
EXAMPLE_A = (
    b"sAN mNPOSGetData 1 0 1 2 1 3039 FFFFE57B AFC8 1 1 12D687 C 1 0 3 1 1 1"
    b" 1 10EA 9C4 1 1388 7530 1 0 B 1 2 64 12D64E 50 5 3E8 76 7A"
    b" 1 DIST1 3F800000 00000000 0 FA 12D644 3 1388 1388 0"
    b" 1 RSSI1 3F800000 00000000 0 FA 12D644 3 C8 C8 0"
)


def test_protocol_example_and_si_conversion() -> None:
    ans = nav350.decode_payload(EXAMPLE_A, "A")
    assert isinstance(ans, nav350.PoseDataAnswer)
    # The encoder writes the device's own token format (upper-case hex, no leading zeros,
    # two's complement, 8-digit floats): the documented answer comes back byte for byte.
    assert nav350.encode_payload(ans, "A") == EXAMPLE_A
    assert ans.pose == nav350.PoseData(12345, -6789, 45000)
    assert ans.pose_opt == nav350.PoseOptData(1, 0x12D687, 12, 1, 0, 3)
    assert ans.landmarks is not None and len(ans.landmarks.reflectors) == 1
    r = ans.landmarks.reflectors[0]
    assert r.cartesian == (4330, 2500) and r.polar == (5000, 30000)
    assert r.opt is not None and r.opt.global_id == 11 and r.opt.size == 80
    scan = nav350.to_scan(ans)
    assert scan.stamp_ms == 0x12D644
    np.testing.assert_array_equal(scan.ranges[:2], [5.0, 5.0])
    assert math.isnan(scan.ranges[2])  # 0 = no return
    assert scan.angle_step == pytest.approx(math.radians(0.25))
    assert scan.time_increment == pytest.approx(0.125 / 1440)
    dp = scan.device_pose
    assert dp is not None
    assert (dp.x, dp.y) == pytest.approx((12.345, -6.789))
    assert dp.theta == pytest.approx(math.pi / 4)
    assert dp.reflectors_used == 3 and dp.timestamp_ms == 0x12D687
    assert dp.mean_deviation == pytest.approx(0.012)
    (obs,) = scan.reflectors
    assert obs.distance == pytest.approx(5.0) and obs.bearing == pytest.approx(math.pi / 6)
    assert (obs.x, obs.y) == pytest.approx((4.330127, 2.5))
    assert obs.global_id == 11 and obs.size == pytest.approx(0.08)
    np.testing.assert_array_equal(scan.rssi, [200.0, 200.0, 0.0])


@pytest.mark.parametrize(
    ("phi_mdeg", "theta"),
    [(0, 0.0), (90_000, math.pi / 2), (180_000, math.pi), (270_000, -math.pi / 2),
     (359_999, -math.radians(0.001))],
)
def test_device_heading_wraps(phi_mdeg: int, theta: float) -> None:
    ans = nav350.PoseDataAnswer(
        pose=nav350.PoseData(0, 0, phi_mdeg),
        dist=nav350.Channel("DIST1", 1.0, 0.0, 0, 250, 7, np.full(1440, 1000, np.uint32)),
    )
    dp = nav350.to_scan(ans).device_pose
    assert dp is not None and dp.theta == pytest.approx(theta, abs=1e-12)
    assert -math.pi < dp.theta <= math.pi


def test_decimal_host_tokens_accepted() -> None:
    # Host → device numbers may be decimal with a sign; both forms decode alike.
    assert nav350.decode_payload(b"sMN mNPOSSetPose +1000 -2000 +45000", "A") == (
        nav350.SetPoseRequest(1000, -2000, 45000)
    )
    assert nav350.decode_payload(b"sMN mNPOSSetPose 3E8 FFFFF830 AFC8", "A") == (
        nav350.SetPoseRequest(1000, -2000, 45000)
    )
    assert nav350.encode_payload(nav350.SetPoseRequest(1000, -2000, 45000), "A") == (
        b"sMN mNPOSSetPose +1000 -2000 +45000"
    )


def test_error_code_4_answer_still_yields_scan() -> None:
    ans = nav350.PoseDataAnswer(
        error_code=4,
        dist=nav350.Channel("DIST1", 1.0, 0.0, 0, 250, 99, np.full(1440, 2000, np.uint32)),
    )
    for d in DIALECTS:
        back = nav350.decode(nav350.frame_one(nav350.encode(ans, d)))
        scan = nav350.to_scan(back)  # type: ignore[arg-type]
        assert scan.device_pose is None and scan.n == 1440 and scan.stamp_ms == 99


def test_to_scan_without_dist_is_an_error() -> None:
    with pytest.raises(DecodeError, match=r"^sAN mNPOSGetData has no DIST1 channel \(mask 0\)$"):
        nav350.to_scan(nav350.PoseDataAnswer(mask=0))


# --------------------------------------------------------- malformed input table
_DIST_HDR = b"DIST1 3F800000 00000000 0 FA 12D644"
MALFORMED_DECODE = [
    ("A", b"", "empty telegram"),
    ("A", b"sA", "telegram too short for a command type (2 bytes)"),
    ("A", b"xAN foo", "bad command type 'xAN'"),
    ("A", b"sANfoo", "missing space after command type 'sAN'"),
    # One space between command type and name: a second one leaves the name empty.
    ("A", b"sAN  SetAccessMode 1", "missing name after 'sAN'"),
    ("B", b"sAN  SetAccessMode \x01", "missing name after 'sAN'"),
    ("A", b"sAN SetAccessMode", "missing token for success"),
    ("A", b"sAN SetAccessMode 1 2", "1 unexpected trailing tokens after sAN SetAccessMode"),
    ("A", b"sAN SetAccessMode G", "bad hex token 'G' for success"),
    ("A", b"sAN SetAccessMode 100", "hex token '100' too long for u8 success"),
    ("A", b"sAN SetAccessMode 0x1", "bad hex token '0x1' for success"),
    ("A", b"sAN SetAccessMode 1_0", "bad hex token '1_0' for success"),
    ("A", b"sAN SetAccessMode  1", "empty token for success"),
    ("A", b"sMN mNPOSSetPose + 0 0", "bad decimal token '+' for x"),
    ("A", b"sMN mNPOSSetPose +1e3 0 0", "bad decimal token '+1e3' for x"),
    # The sign's next character is checked too (int() would raise ValueError, not DecodeError).
    ("A", b"sMN mNPOSSetPose +x5 0 0", "bad decimal token '+x5' for x"),
    ("A", b"sMN mNEVAChangeState +256", "mode value 256 out of range for u8"),
    ("A", b"sAN mNPOSGetData 1 0 1 2 0 0 1 DIST1 3F80000G", "bad hex token '3F80000G' for DIST1 scaleFactor"),
    ("A", b"sAN mNEVAChangeState 0", "missing token for mode"),
    ("A", b"sAN mNPOSGetData 1 0 1 2 0 0 1 " + _DIST_HDR + b" 3 1 2 Q 0",
     "bad hex token 'Q' in DIST1 data"),
    ("A", b"sAN mNPOSGetData 1 0 1 2 0 0 1 " + _DIST_HDR + b" 5A0 1 2 3",
     "count 1440 of DIST1 data exceeds the telegram (3 tokens left)"),
    ("A", b"sAN mNPOSGetData 1 0 1 2 0 0 3", "scanDataValid 3: at most 2 channels (DIST1, ANGL1)"),
    ("A", b"sAN mNPOSGetData 1 0 1 2 0 0 1 XYZW1 3F800000 0 0 FA 0 0 0",
     "unexpected scan channel 'XYZW1'"),
    ("A", b"sAN mNPOSGetData 1 0 1 2 0 1 1 2 1", "missing token for reflector 0 x"),
    ("A", b"sFA", "missing token for sFA code"),
    ("B", b"sAN SetAccessMode ", "telegram too short for success: need 1 bytes at offset 0, 0 left"),
    ("B", b"sAN mNEVAChangeState \x00", "telegram too short for mode: need 1 bytes at offset 1, 0 left"),
    ("B", b"sAN SetAccessMode \x01\x00", "1 unexpected trailing bytes after sAN SetAccessMode"),
    ("B", b"sAN mNPOSGetData \x00\x01\x00\x01\x02\x00\x00\x00\x00\x00\x01DIST1"
     b"\x3f\x80\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\xfa\x00\x00\x00\x00\x05\xa0\x00\x00",
     "count 1440 of DIST1 data exceeds the telegram (2 bytes left)"),
    ("B", b"sFA\x00", "telegram too short for sFA code: need 2 bytes at offset 0, 1 left"),
]


@pytest.mark.parametrize(("dialect", "payload", "error"), MALFORMED_DECODE)
def test_malformed_decode_table(dialect: str, payload: bytes, error: str) -> None:
    with pytest.raises(DecodeError) as ei:
        nav350.decode_payload(payload, dialect)  # type: ignore[arg-type]
    assert str(ei.value) == error


MALFORMED_FRAMES = [
    ("B", b"\x02\x02\x02\x02\x00\x00\x00\x03sFA\x00",
     "CoLa B checksum mismatch: computed 0x74, received 0x00"),
    ("B", b"\x02\x02\x02\x02\x00\x00\x00\x00\x00", "CoLa B frame with zero payload length"),
    ("B", b"\x02\x02\x02\x02\x00\x20\x00\x00", "CoLa B payload length 2097152 exceeds limit 1048576"),
    ("A", b"\x02sAN Set\x02sFA 1\x03", "CoLa A frame interrupted by STX after 7 bytes"),
    ("A", b"\x02" + b"1 " * 20_000 + b"\x03", "CoLa A frame exceeds 35000 bytes without ETX"),
    ("A", b"\x02sFA 1", "incomplete telegram (6 bytes buffered)"),
    ("A", b"xx\x02sFA 1\x03", "2 bytes outside any frame"),
]


@pytest.mark.parametrize(("dialect", "data", "error"), MALFORMED_FRAMES)
def test_malformed_frame_table(dialect: str, data: bytes, error: str) -> None:
    with pytest.raises(FramingError) as ei:
        nav350.frame_one(data, dialect)  # type: ignore[arg-type]
    assert str(ei.value) == error


def test_checksum_is_xor_of_payload() -> None:
    payload = bytes(range(1, 200))
    want = 0
    for b in payload:
        want ^= b
    assert nav350.xor_checksum(payload) == want
    assert nav350.encode_payload(nav350.ErrorAnswer(1), "B") == b"sFA\x00\x01"


# ------------------------------------------------------------------- fuzzing
def _decode_checked(payload: bytes, dialect: str) -> nav350.Message | None:
    """Decode, allowing only DecodeError; what is accepted must be a well-formed message:
    it encodes again and decodes back to itself (a decoder that lets garbage through as a
    half-built message fails here)."""
    try:
        m = nav350.decode_payload(payload, dialect)  # type: ignore[arg-type]
    except DecodeError:
        return None
    again = nav350.decode_payload(nav350.encode_payload(m, dialect), dialect)  # type: ignore[arg-type]
    assert again == m, (payload, m, again)
    if isinstance(m, nav350.PoseDataAnswer | nav350.ScanDataTelegram):
        with contextlib.suppress(DecodeError):  # e.g. an answer with no distance channel
            nav350.to_scan(m)
    return m


def _mutate(payload: bytearray, op: str, i: int, flip: int, insert: bytes) -> bytes:
    if op == "truncate":
        del payload[i:]
    elif op == "flip" and payload:
        payload[i] ^= flip
    else:
        payload[i:i] = insert
    return bytes(payload)


@settings(max_examples=300, deadline=None)
@given(
    msg=st.sampled_from(sorted(messages)).flatmap(lambda k: messages[k]),
    dialect=st.sampled_from(DIALECTS),
    data=st.data(),
)
def test_mutated_telegrams_raise_only_decode_error(
    msg: nav350.Message, dialect: str, data: st.DataObject
) -> None:
    payload = nav350.encode_payload(msg, dialect)  # type: ignore[arg-type]
    # The control: the unmutated telegram decodes to the message (a decoder that raises
    # DecodeError for everything fails here).
    assert _decode_checked(payload, dialect) == msg
    op = data.draw(st.sampled_from(["truncate", "flip", "insert"]))
    i = data.draw(st.integers(0, max(len(payload) - 1, 0)))
    mutated = _mutate(bytearray(payload), op, i, data.draw(st.integers(1, 255)),
                      data.draw(st.binary(min_size=1, max_size=8)))
    _decode_checked(mutated, dialect)


def test_mutated_telegrams_are_refused_and_accepted_in_measured_shares() -> None:
    """The documented mNPOSGetData answer in both dialects, mutated 600 times each (seeded) and
    counted: a decoder that accepts everything, or refuses everything, is out of the bands."""
    import random

    rng = random.Random(20261215)
    ans = nav350.decode_payload(EXAMPLE_A, "A")
    shares = {}
    for dialect in DIALECTS:
        payload = nav350.encode_payload(ans, dialect)  # type: ignore[arg-type]
        counts = {"truncate": [0, 0], "flip": [0, 0], "insert": [0, 0]}
        for _ in range(600):
            op = rng.choice(sorted(counts))
            mutated = _mutate(bytearray(payload), op, rng.randrange(len(payload)),
                              rng.randrange(1, 256), rng.randbytes(rng.randrange(1, 9)))
            counts[op][_decode_checked(mutated, dialect) is not None] += 1
        shares[dialect] = {op: round(ok / (ok + bad), 3) for op, (bad, ok) in counts.items()}
    # Measured: A truncate 0.067, flip 0.12, insert 0.015; B truncate 0.074, flip 0.801,
    # insert 0.01. A CoLa B flip mostly lands in a binary number (another valid value); a
    # CoLa A flip mostly breaks a token. A cut is accepted only at a field boundary.
    assert shares["A"]["flip"] >= 0.05 and shares["B"]["flip"] >= 0.6, shares
    assert shares["B"]["flip"] <= 0.95 and shares["A"]["flip"] <= 0.4, shares
    for dialect in DIALECTS:
        assert shares[dialect]["truncate"] <= 0.2 and shares[dialect]["insert"] <= 0.1, shares


@settings(max_examples=200, deadline=None)
@given(
    head=st.sampled_from([b"sAN mNPOSGetData ", b"sAN mNLMDGetData ", b"sSN LMDscandata ",
                          b"sRA DeviceIdent ", b"sMN mNPOSSetSpeed ", b"sFA"]),
    body=st.binary(max_size=200),
    dialect=st.sampled_from(DIALECTS),
)
def test_random_bodies_raise_only_decode_error(head: bytes, body: bytes, dialect: str) -> None:
    # The control: a real device's error answer (verbatim from its log) decodes.
    real = b"sFA 1" if dialect == "A" else b"sFA\x00\x01"
    assert _decode_checked(real, dialect) == nav350.ErrorAnswer(1)
    _decode_checked(head + body, dialect)


def test_trailing_space_before_etx_is_tolerated() -> None:
    assert nav350.decode_payload(b"sAN mNEVAChangeState 0 4 ", "A") == (
        nav350.ChangeStateAnswer(0, 4)
    )
    assert nav350.decode_payload(b"sWA NEVACurrLayer ", "A") == nav350.WriteAck("NEVACurrLayer")


# ------------------------------------------------------------------ mNPOSSetSpeed
def test_set_speed_request_bytes_both_dialects() -> None:
    req = nav350.SetSpeedRequest(vx=1500, vy=-20, omega=-45000, timestamp=0x12D687, coord_base=0)
    # CoLa A: host → device numbers are decimal with a sign (as mNPOSSetPose), u32/u8 hex.
    assert nav350.encode_payload(req, "A") == b"sMN mNPOSSetSpeed +1500 -20 -45000 12D687 0"
    assert nav350.decode_payload(b"sMN mNPOSSetSpeed +1500 -20 -45000 12D687 0", "A") == req
    # The hex form of the same numbers (two's complement) decodes alike.
    assert nav350.decode_payload(b"sMN mNPOSSetSpeed 5DC FFEC FFFF5038 12D687 0", "A") == req
    # CoLa B: i16 vx, i16 vy, i32 omega, u32 ts, u8 coordBase, big-endian.
    b = nav350.encode_payload(req, "B")
    assert b == (b"sMN mNPOSSetSpeed " + bytes.fromhex("05dc" "ffec" "ffff5038" "0012d687" "00"))
    assert nav350.decode_payload(b, "B") == req


@pytest.mark.parametrize("dialect", DIALECTS)
def test_set_speed_answer(dialect: str) -> None:
    ans = nav350.SetSpeedAnswer(0)
    raw = nav350.encode(ans, dialect)
    assert nav350.decode(nav350.frame_one(raw)) == ans
    payload = nav350.encode_payload(nav350.SetSpeedAnswer(1), dialect)
    assert payload == (b"sAN mNPOSSetSpeed 1" if dialect == "A" else b"sAN mNPOSSetSpeed \x01")


@pytest.mark.parametrize(("dialect", "payload", "why"), [
    ("A", b"sMN mNPOSSetSpeed +1 +2 +3 0", "missing token for coordBase"),
    ("A", b"sMN mNPOSSetSpeed +40000 0 0 0 0", "vx"),
    ("B", b"sMN mNPOSSetSpeed \x00\x01", "vy"),
    ("A", b"sAN mNPOSSetSpeed", "errorCode"),
])
def test_set_speed_malformed(dialect: str, payload: bytes, why: str) -> None:
    with pytest.raises(DecodeError, match=why):
        nav350.decode_payload(payload, dialect)


def test_speed_request_si_round_trip_and_clamp() -> None:
    req = nav350.speed_request(1.2345, -0.25, math.radians(30.0), 2**32 + 5)
    assert (req.vx, req.vy, req.omega, req.timestamp, req.coord_base) == (1234, -250, 30000, 5, 0)
    vx, vy, om = nav350.speed_si(req)
    assert vx == pytest.approx(1.234) and vy == pytest.approx(-0.25)
    assert om == pytest.approx(math.radians(30.0), abs=1e-9)
    # Garbage speeds are clamped to the i16 width instead of failing the encoder.
    fast = nav350.speed_request(100.0, -100.0, 0.0, 0)
    assert (fast.vx, fast.vy) == (32767, -32767)
    nav350.encode(fast, "B")
    with pytest.raises(ValueError, match="finite"):
        nav350.speed_request(float("nan"), 0.0, 0.0, 0)


# ------------------------------------------- every field named when it is missing
# A layout, field by field, as PROTOCOL.md lists it: (field name the decoder must report, kind,
# count). kind: a reader width, "f32", "name5", "str" (u16 length + bytes, count = its length)
# or "arr:<width>" (count values). Cutting the telegram at every field boundary (CoLa A: after
# every token; CoLa B: at every byte) must name exactly that field, with its exact offsets.
_W = {"u8": 1, "u16": 2, "u32": 4, "i16": 2, "i32": 4, "f32": 4, "name5": 5}
_R0 = "reflector 0"


def _channel_fields(name: str, label: str, kind: str, n: int, with_ts: bool) -> list[tuple]:
    return [
        (f"{label} name", "name5", 1), (f"{name} scaleFactor", "f32", 1),
        (f"{name} scaleOffset", "f32", 1), (f"{name} startAngle", "i32", 1),
        (f"{name} angleRes", "u16", 1),
        *([(f"{name} timestampStart", "u32", 1)] if with_ts else []),
        (f"{name} numData", "u16", 1), (f"{name} data", f"arr:{kind}", n),
    ]


POSE_ANSWER_FIELDS = [
    ("version", "u16", 1), ("errorCode", "u8", 1), ("wait", "u8", 1), ("mask", "u8", 1),
    ("poseDataValid", "u16", 1), ("x", "i32", 1), ("y", "i32", 1), ("phi", "u32", 1),
    ("optPoseDataValid", "u16", 1), ("outputMode", "u8", 1), ("timestamp", "u32", 1),
    ("meanDev", "i32", 1), ("navMode", "u8", 1), ("infoState", "u32", 1),
    ("quantUsedReflectors", "u8", 1), ("landmarkDataValid", "u16", 1),
    ("landmarkFilter", "u8", 1), ("numReflectors", "u16", 1),
    (f"{_R0} cartesianValid", "u16", 1), (f"{_R0} x", "i32", 1), (f"{_R0} y", "i32", 1),
    (f"{_R0} polarValid", "u16", 1), (f"{_R0} dist", "u32", 1), (f"{_R0} phi", "u32", 1),
    (f"{_R0} optValid", "u16", 1), (f"{_R0} localID", "u16", 1),
    (f"{_R0} globalID", "u16", 1), (f"{_R0} type", "u8", 1), (f"{_R0} subType", "u16", 1),
    (f"{_R0} quality", "u16", 1), (f"{_R0} timestamp", "u32", 1), (f"{_R0} size", "u16", 1),
    (f"{_R0} hitCount", "u16", 1), (f"{_R0} meanEcho", "u16", 1),
    (f"{_R0} startIndex", "u16", 1), (f"{_R0} endIndex", "u16", 1),
    ("scanDataValid", "u16", 1),
    *_channel_fields("DIST1", "scan channel", "u32", 3, True),
    *_channel_fields("ANGL1", "scan channel", "u32", 3, True),
    ("remissionDataValid", "u16", 1),
    *_channel_fields("RSSI1", "remission channel", "u16", 3, True),
]
FULL_POSE_ANSWER = nav350.PoseDataAnswer(
    version=1, error_code=0, wait=1, mask=2,
    pose=nav350.PoseData(12345, -6789, 45000),
    pose_opt=nav350.PoseOptData(1, 0x12D687, 12, 1, 0, 3),
    landmarks=nav350.LandmarkData(1, (nav350.Reflector(
        (4330, 2500), (5000, 30000),
        nav350.ReflectorOptData(0, 11, 1, 2, 100, 0x12D64E, 80, 5, 1000, 118, 122)),)),
    dist=nav350.Channel("DIST1", 1.0, 0.0, 0, 250, 0x12D644, np.array([5000, 5000, 0], np.uint32)),
    angl=nav350.Channel("ANGL1", 1.0, 0.0, 0, 250, 0x12D644, np.array([0, 250, 500], np.uint32)),
    rssi=nav350.Channel("RSSI1", 1.0, 0.0, 0, 250, 0x12D644, np.array([200, 200, 0], np.uint32)),
)
LMD_FIELDS = [
    ("version", "u16", 1), ("device number", "u16", 1), ("serial number", "u32", 1),
    ("device status high", "u8", 1), ("device status low", "u8", 1),
    ("telegram counter", "u16", 1), ("scan counter", "u16", 1),
    ("time since start", "u32", 1), ("time of transmission", "u32", 1),
    ("input status high", "u8", 1), ("input status low", "u8", 1),
    ("output status high", "u8", 1), ("output status low", "u8", 1),
    ("reserved high", "u8", 1), ("reserved low", "u8", 1),
    ("scan frequency", "u32", 1), ("measurement frequency", "u32", 1),
    ("encoder count", "u16", 1), ("encoder 0 position", "u32", 1), ("encoder 0 speed", "u16", 1),
    ("16-bit channel count", "u16", 1), *_channel_fields("DIST1", "16-bit channel", "u16", 2, False),
    ("8-bit channel count", "u16", 1), *_channel_fields("RSSI1", "8-bit channel", "u8", 2, False),
]
FULL_LMD = nav350.ScanDataTelegram(
    1, 7, 0x1234567, 0x0102, 9, 10, 1_000_000, 1_000_500, 0x0304, 0x0506, 0x0708, 5000, 30_000,
    ((0x10000, 3),),
    (nav350.Channel("DIST1", 1.0, 0.0, -450_000, 5000, 0, np.array([1000, 0], np.uint32)),),
    (nav350.Channel("RSSI1", 1.0, 0.0, -450_000, 5000, 0, np.array([9, 200], np.uint32)),),
    b"",
)
FIELD_LAYOUTS: list[tuple[nav350.Message, list[tuple]]] = [
    (FULL_POSE_ANSWER, POSE_ANSWER_FIELDS),
    (FULL_LMD, LMD_FIELDS),
    (nav350.SetAccessModeRequest(3, 0xF4724744), [("level", "u8", 1), ("password", "u32", 1)]),
    (nav350.ChangeStateRequest(4), [("mode", "u8", 1)]),
    (nav350.GetPoseDataRequest(1, 2), [("wait", "u8", 1), ("mask", "u8", 1)]),
    (nav350.GetLandmarkDataRequest(0, 1), [("wait", "u8", 1), ("mask", "u8", 1)]),
    (nav350.SetPoseRequest(1000, -2000, 45000), [("x", "i32", 1), ("y", "i32", 1), ("phi", "i32", 1)]),
    (nav350.SetSpeedRequest(1500, -20, -45000, 7, 1),
     [("vx", "i16", 1), ("vy", "i16", 1), ("omega", "i32", 1), ("timestamp", "u32", 1),
      ("coordBase", "u8", 1)]),
    (nav350.SetAccessModeAnswer(1), [("success", "u8", 1)]),
    (nav350.ChangeStateAnswer(0, 4), [("errorCode", "u8", 1), ("mode", "u8", 1)]),
    (nav350.SetSpeedAnswer(0), [("errorCode", "u8", 1)]),
    (nav350.DeviceStateAnswer(2), [("state", "u8", 1)]),
    (nav350.DeviceIdentAnswer("NAV350", "V1.2"), [("device name", "str", 6), ("version", "str", 4)]),
    (nav350.EventRequest("mNPOSPoseData", 1), [("enable", "u8", 1)]),
    (nav350.EventAck("mNPOSPoseData", 0), [("enable", "u8", 1)]),
    (nav350.WriteVariableRequest("NLMDLandmarkDataFormat", (0, 1, 1)),
     [(f"NLMDLandmarkDataFormat value {i}", "u8", 1) for i in range(3)]),
    (nav350.ErrorAnswer(3), [("sFA code", "u16", 1)]),
]


def _expected_cuts_a(fields: list[tuple]) -> list[str]:
    """The error of the CoLa A telegram cut after 0, 1, 2, … tokens."""
    out = []
    for name, kind, n in fields:
        if kind == "str":
            out += [f"missing token for {name} length", f"{name} length {n} exceeds the telegram"]
        elif kind.startswith("arr:"):
            out += [f"count {n} of {name} exceeds the telegram ({j} tokens left)" for j in range(n)]
        else:
            out.append(f"missing token for {name}")
    return out


def _expected_cuts_b(fields: list[tuple]) -> list[str]:
    """The error of the CoLa B telegram cut after 0, 1, 2, … argument bytes."""
    out: list[str] = []

    def short(name: str, w: int) -> None:
        p = len(out)
        out.extend(f"telegram too short for {name}: need {w} bytes at offset {p}, {k} left"
                   for k in range(w))

    for name, kind, n in fields:
        if kind == "str":
            short(f"{name} length", 2)
            short(name, n)
        elif kind.startswith("arr:"):
            total = n * _W[kind[4:]]
            out += [f"count {n} of {name} exceeds the telegram ({k} bytes left)"
                    for k in range(total)]
        else:
            short(name, _W[kind])
    return out


@pytest.mark.parametrize(("msg", "fields"), FIELD_LAYOUTS,
                         ids=[type(m).__name__ for m, _ in FIELD_LAYOUTS])
def test_every_field_is_named_when_the_telegram_stops_before_it(
    msg: nav350.Message, fields: list[tuple]
) -> None:
    """Mutation survivors (docs/testing.md): a reader given the wrong field name
    (``r.uint("u16", None)``, ``"XXversionXX"``), a wrong offset or a wrong count of what is
    left decoded every good telegram alike; only a cut telegram's error text shows it."""
    for dialect, expected in (("A", _expected_cuts_a(fields)), ("B", _expected_cuts_b(fields))):
        payload = nav350.encode_payload(msg, dialect)  # type: ignore[arg-type]
        args = nav350.split_header(payload, dialect)[2]  # type: ignore[arg-type]
        head = payload[: len(payload) - len(args)]
        assert nav350.decode_payload(payload, dialect) == msg  # type: ignore[arg-type]
        if dialect == "A":
            toks = args.split(b" ")
            assert len(toks) == len(expected), (dialect, toks)
            cuts = [head + b" ".join(toks[:i]) for i in range(len(toks))]
        else:
            assert len(args) == len(expected), (dialect, args)
            cuts = [head + args[:i] for i in range(len(args))]
        got = []
        for cut in cuts:
            with pytest.raises(DecodeError) as ei:
                nav350.decode_payload(cut, dialect)  # type: ignore[arg-type]
            got.append(str(ei.value))
        assert got == expected, dialect
        if not isinstance(msg, nav350.ScanDataTelegram):  # LMDscandata keeps a free tail
            what = "sFA" if isinstance(msg, nav350.ErrorAnswer) else (
                f"{nav350.msg_cmd(msg)} {nav350.msg_name(msg)}")
            extra, unit = (b" 0 0", "tokens") if dialect == "A" else (b"\x00\x00", "bytes")
            with pytest.raises(DecodeError) as ei:
                nav350.decode_payload(payload + extra, dialect)  # type: ignore[arg-type]
            assert str(ei.value) == f"2 unexpected trailing {unit} after {what}"


def test_speed_request_every_argument_and_exact_refusal() -> None:
    """Mutation survivors in ``speed_request``: ``coord_base`` dropped (the default 0 stood in),
    vy scaled by 1001 (−0.25 m/s rounds alike) and the refusal's text replaced ("finite" still
    matched)."""
    req = nav350.speed_request(0.5, 1.0, 0.0, 9, coord_base=nav350.COORD_BASE_WORLD)
    assert (req.vx, req.vy, req.omega, req.timestamp, req.coord_base) == (500, 1000, 0, 9, 1)
    for bad in ((float("inf"), 0.0, 0.0), (0.0, float("nan"), 0.0), (0.0, 0.0, float("-inf"))):
        with pytest.raises(ValueError) as ei:
            nav350.speed_request(*bad, 0)
        assert str(ei.value) == "speed must be finite"


def test_cola_b_string_length_is_unsigned() -> None:
    """Mutation survivor: the CoLa B string length packed as ``>h`` (signed). A string of
    32 768 bytes (well inside the 1 MiB frame limit) must still encode and come back."""
    ident = nav350.DeviceIdentAnswer("N" * 32_768, "V1")
    payload = nav350.encode_payload(ident, "B")
    assert payload[len(b"sRA DeviceIdent "):][:2] == b"\x80\x00"
    assert nav350.decode(nav350.frame_one(nav350.frame(payload, "B"))) == ident


def test_is_pose_answer_payload_exact_prefixes() -> None:
    """Mutation survivors (reached by no nav350 test): either prefix dropped, lower- or
    upper-cased. Both answers, in both dialects, are pose answers; near misses are not."""
    for msg in (nav350.PoseDataAnswer(command="mNPOSGetData"),
                nav350.PoseDataAnswer(command="mNLMDGetData")):
        for d in DIALECTS:
            assert nav350.is_pose_answer_payload(nav350.encode_payload(msg, d)) is True  # type: ignore[arg-type]
    for other in (b"sMN mNPOSGetData 1 2", b"sAN mNPOSSetSpeed 0", b"san mnposgetdata 1",
                  b"SAN MNLMDGETDATA 1", b"sAN mNLMDGetDat", b""):
        assert nav350.is_pose_answer_payload(other) is False, other


def test_readers_done_and_rest() -> None:
    """Mutation survivors (reached by no nav350 test): ``done()`` as ``>`` (a reader exactly at
    its end is done), and ``rest()`` leaving the position inside the arguments."""
    from roompose.nav350.wire import BinReader, TokenReader

    b = BinReader(b"\x07")
    assert b.done() is False and b.uint("u8", "v") == 7 and b.done() is True
    a = TokenReader(b"7 ")  # a trailing separator before ETX
    assert a.uint("u8", "v") == 7 and a.done() is True
    for r in (TokenReader(b"1 2 3"), BinReader(b"\x01\x02\x03")):
        r.uint("u8", "v")
        assert r.rest() in (b"2 3", b"\x02\x03")
        assert r.done() is True and r.rest() == b""
        r.finish("x")  # nothing is left after rest(): no trailing-token error


def test_distinct_channels_hash_apart() -> None:
    """Mutation survivor: ``Channel.__hash__`` returning one constant (every channel in one
    hash bucket). Equal channels hash alike, channels differing in name, start, step or length
    do not."""
    base = nav350.Channel("DIST1", 1.0, 0.0, 0, 250, 0, np.zeros(3, np.uint32))
    same = nav350.Channel("DIST1", 1.0, 0.0, 0, 250, 0, np.zeros(3, np.uint32))
    assert base == same and hash(base) == hash(same)
    others = [
        nav350.Channel("RSSI1", 1.0, 0.0, 0, 250, 0, np.zeros(3, np.uint32)),
        nav350.Channel("DIST1", 1.0, 0.0, 5, 250, 0, np.zeros(3, np.uint32)),
        nav350.Channel("DIST1", 1.0, 0.0, 0, 500, 0, np.zeros(3, np.uint32)),
        nav350.Channel("DIST1", 1.0, 0.0, 0, 250, 0, np.zeros(4, np.uint32)),
    ]
    assert len({hash(c) for c in [base, *others]}) == 5


def test_decoded_channels_hold_uint32() -> None:
    """Mutation survivor: the CoLa B array reader returning float64 (``astype(None)``); values
    compare equal, but the channels are declared uint32 (and twice the memory otherwise)."""
    for d in DIALECTS:
        back = nav350.decode_payload(nav350.encode_payload(FULL_POSE_ANSWER, d), d)  # type: ignore[arg-type]
        assert isinstance(back, nav350.PoseDataAnswer)
        for ch in (back.dist, back.angl, back.rssi):
            assert ch is not None and ch.data.dtype == np.uint32, (d, ch)


@pytest.mark.parametrize(
    ("region", "n", "kind", "message"),
    [
        (b"1 G 3", 3, "u16", "bad hex token 'G' in dist"),
        (b"1 2", 3, "u16", "dist: expected 3 values, found 2"),
        (b"1 2 3 4", 3, "u16", "dist: expected 3 values, found 4"),
        (b"1 12345 3", 3, "u16", "hex token longer than u16 in dist"),
        (b"1 \t 3", 3, "u16", "bad hex token '\\t' in dist"),
        (b"1  3", 3, "u16", "empty token in dist"),
    ],
)
def test_hex_array_refusals_name_the_field_and_the_token(
    region: bytes, n: int, kind: str, message: str
) -> None:
    """`parse_hex_array`, the vectorised CoLa A array reader, next to its control case: an
    empty count is an empty uint32 array, good tokens are read, a bad token is named by its
    position (here not the last one), a wrong count and a token too wide for its type are refused
    with their exact texts. Catches `np.zeros(None)` or a float array for n = 0, the bad token
    looked up over the whole array (`first = None`: names '3'), the count off by one in the
    text, the tokens split on any whitespace (`split(None)`: a tab is no separator), and the
    texts emptied (`DecodeError(None)`)."""
    from roompose.nav350.wire import parse_hex_array

    empty = parse_hex_array(b"", 0, "u16", "dist")
    assert empty.shape == (0,) and empty.dtype == np.uint32
    assert parse_hex_array(b"1 FF 10", 3, "u16", "dist").tolist() == [1, 0xFF, 0x10]
    with pytest.raises(DecodeError, match=f"^{re.escape(message)}$"):
        parse_hex_array(region, n, kind, "dist")


@pytest.mark.parametrize("dialect", ["A", "B"])
def test_reflector_limit_and_remission_name_are_exact(dialect: str) -> None:
    """256 reflectors (the decoder's MAX_REFLECTORS) decode, 257 are refused with the count and
    the limit named; a remission channel not named RSSI… is refused by name, next to the RSSI1
    control. Catches `>=` for `>` at the reflector limit and either refusal's text emptied
    (`DecodeError(None)`)."""
    ch = np.array([1000, 1000], np.uint32)
    dist = nav350.Channel("DIST1", 1.0, 0.0, 0, 250, 7, ch)

    def answer(n: int, rssi_name: str = "RSSI1") -> nav350.PoseDataAnswer:
        refl = tuple(nav350.Reflector(cartesian=(i, -i)) for i in range(n))
        return nav350.PoseDataAnswer(
            landmarks=nav350.LandmarkData(0, refl), dist=dist,
            rssi=nav350.Channel(rssi_name, 1.0, 0.0, 0, 250, 7, ch),
        )

    ok = answer(256)
    raw = nav350.encode_payload(ok, dialect)  # type: ignore[arg-type]
    assert nav350.decode_payload(raw, dialect) == ok  # type: ignore[arg-type]
    too_many = nav350.encode_payload(answer(257), dialect)  # type: ignore[arg-type]
    with pytest.raises(DecodeError, match=r"^numReflectors 257 exceeds 256$"):
        nav350.decode_payload(too_many, dialect)  # type: ignore[arg-type]
    not_rssi = nav350.encode_payload(answer(1, "DIST2"), dialect)  # type: ignore[arg-type]
    with pytest.raises(DecodeError, match=r"^unexpected remission channel 'DIST2'$"):
        nav350.decode_payload(not_rssi, dialect)  # type: ignore[arg-type]


def test_long_hex_arrays_and_token_reader_edges() -> None:
    """Past the 65 536-byte index cache `parse_hex_array` builds its own index; `TokenReader`'s
    empty array is uint32, an empty or 9-digit float token is refused, and an array asked for
    after the last separator names 0 tokens left. Catches the cache used for any size (a short
    index), `np.arange(None)`/`np.arange(dtype=...)`, `np.zeros(0)` as float, `not tok and ...`
    (an empty token read as 0.0), `len(tok) > 9` and its text emptied, and `start <= len(data)`
    (an empty token parsed instead of the count refused)."""
    from roompose.nav350.wire import TokenReader, parse_hex_array

    n = 20_000  # 80 000 bytes
    assert parse_hex_array(b" ".join([b"ABC"] * n), n, "u16", "d").tolist() == [0xABC] * n
    assert TokenReader(b"").array("u16", 0, "x").dtype == np.uint32
    assert TokenReader(b"3F800000").f32("x") == 1.0
    with pytest.raises(DecodeError, match=r"^bad hex token '' for x$"):
        TokenReader(b" 1").f32("x")
    with pytest.raises(DecodeError, match=r"^hex token '123456789' too long for float x$"):
        TokenReader(b"123456789").f32("x")
    r = TokenReader(b"1 ")
    assert r.uint("u8", "a") == 1
    with pytest.raises(DecodeError, match=r"^count 1 of x exceeds the telegram \(0 tokens left\)$"):
        r.array("u16", 1, "x")


def test_writers_refuse_array_values_outside_the_kind_at_its_bounds() -> None:
    """Mutation survivors (``BinWriter.array``, ``TokenWriter.array``): the range check with
    ``and`` for ``or`` (a negative value alone passed), ``>`` for ``>=`` at 2^bits, the bound
    doubled or of 9 bits a byte, the refusal without its text. Each kind at its largest value
    is written (and reads back), one more or −1 is refused."""
    from roompose.nav350.wire import BinReader, BinWriter, TokenReader, TokenWriter

    for kind, bits in (("u8", 8), ("u16", 16), ("u32", 32)):
        top = (1 << bits) - 1
        for w in (BinWriter(), TokenWriter()):
            w.array(kind, np.array([0, top], dtype=np.uint64))
            data = w.getvalue()
            r = BinReader(data) if isinstance(w, BinWriter) else TokenReader(data)
            assert r.array(kind, 2, "x").tolist() == [0, top]
            for bad in ([top + 1], [-1], [5, -1], [0, 1 << (bits + 1)]):
                with pytest.raises(ValueError) as ei:
                    w.array(kind, np.array(bad, dtype=np.int64))
                assert str(ei.value) == f"array values do not fit {kind}", (kind, bad)


def test_token_reader_general_path_signs_and_hex_letters() -> None:
    """Mutation survivors (``_parse_num``, ``TokenReader.uint``): a token the hex fast path
    leaves — ``+200`` for a u8 is an unsigned decimal and fits (the general path was called
    with ``signed=True``: refused as out of i8's range); a token starting with ``X`` is a bad
    hex token, not a bad decimal one (the sign test ``in b"XX+-XX"``)."""
    from roompose.nav350.wire import TokenReader

    r = TokenReader(b"+200 -5 +255")
    assert (r.uint("u8", "a"), r.sint("i8", "b"), r.uint("u8", "c")) == (200, -5, 255)
    with pytest.raises(DecodeError) as ei:
        TokenReader(b"+256").uint("u8", "a")
    assert str(ei.value) == "a value 256 out of range for u8"
    for tok in (b"X1", b"XX", b"x+1"):
        with pytest.raises(DecodeError) as ei:
            TokenReader(tok).uint("u16", "f")
        assert str(ei.value) == f"bad hex token {tok.decode()!r} for f", tok


def test_channels_are_equal_only_when_every_field_and_value_is() -> None:
    """Mutation survivors (``Channel.__eq__``, ``_arrays_equal``): an ``or`` for any ``and``
    between the compared fields, data compared by shape only, absent data equal to present
    data or unequal to absent data. Channels that differ in one field alone are unequal."""
    from dataclasses import replace

    from roompose.nav350.messages import Channel

    base = Channel("DIST1", 1.0, 0.0, -180_000, 250, 12, np.arange(4, dtype=np.uint32))
    assert base == replace(base, data=np.arange(4, dtype=np.uint32))
    assert replace(base, data=None) == replace(base, data=None)  # type: ignore[arg-type]
    for change in ({"name": "DIST2"}, {"scale_factor": 2.0}, {"scale_offset": 1.0},
                   {"start_angle": 0}, {"angle_res": 500}, {"timestamp_start": 13},
                   {"data": np.array([0, 1, 2, 4], dtype=np.uint32)},
                   {"data": np.arange(5, dtype=np.uint32)}, {"data": None}):
        other = replace(base, **change)  # type: ignore[arg-type]
        assert base != other and other != base, change
    # NaN scale factors compare bit-wise: equal to themselves.
    nan = replace(base, scale_factor=float("nan"))
    assert nan == replace(base, scale_factor=float("nan")) and nan != base


def test_token_writer_writes_signed_values_in_hex_unless_told_and_names_are_five_bytes() -> None:
    """Mutation survivors: ``TokenWriter``'s ``decimal_signed`` default (``True`` passed: every
    encoder passes it explicitly) — a plain writer sends −5 as the two's complement ``FB``, a
    decimal one as ``-5``; ``BinWriter.name5``'s refusal text."""
    from roompose.nav350.wire import BinWriter, TokenWriter

    w = TokenWriter()
    w.sint("i8", -5)
    w.sint("i16", 300)
    assert w.getvalue() == b"FB 12C"
    d = TokenWriter(decimal_signed=True)
    d.sint("i8", -5)
    assert d.getvalue() == b"-5"
    with pytest.raises(ValueError) as ei:
        BinWriter().name5("DIST")
    assert str(ei.value) == "channel name 'DIST' is not 5 bytes"


def test_an_error_answer_has_no_name() -> None:
    """``msg_name`` of ``sFA`` is empty, as documented: the telegram is ``sFA <code>`` with no
    name, and a log or matcher keyed by (command, name) must not invent one."""
    assert nav350.msg_name(nav350.ErrorAnswer(3)) == ""
    assert nav350.msg_cmd(nav350.ErrorAnswer(3)) == "sFA"


@pytest.mark.parametrize("dialect", ["A", "B"])
def test_a_reflector_with_every_block_reads_as_block_by_block(dialect: str) -> None:
    """A reflector with all three blocks is read in one call (`_FULL`); one with a block missing,
    a flag of another non-zero value, or a field not in the plain form goes block by block.
    Either way the values (negative coordinates included) are the same, and a bad field is
    named. Catches the one-call path taken when a flag is 0 (the blocks after it then misread),
    its signed fields left unsigned, and a refusal that no longer names the field."""
    from roompose.nav350 import codec
    from roompose.nav350.wire import (
        ArgReader,
        ArgWriter,
        BinReader,
        BinWriter,
        TokenReader,
        TokenWriter,
    )

    opt = nav350.ReflectorOptData(0, 11, 1, 2, 100, 0x12D64E, 80, 5, 1000, 118, 122)
    want = nav350.Reflector((-4330, 2500), (5000, 30000), opt)
    w: ArgWriter = TokenWriter() if dialect == "A" else BinWriter()
    codec._write_reflector(w, want)
    body = w.getvalue()

    def reader(b: bytes) -> ArgReader:
        return TokenReader(b) if dialect == "A" else BinReader(b)

    r = reader(body)
    assert codec._read_reflector(r, 0) == want and r.done()
    # a block missing, with enough tokens after it to fill the one-call layout
    # (small values: shifted by a block, every token still fits the field it would be read as)
    small = nav350.ReflectorOptData(1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1)
    for partial in (nav350.Reflector(None, (1, 1), small), nav350.Reflector((1, 1), None, small),
                    nav350.Reflector((1, 1), (1, 1), None)):
        w2: ArgWriter = TokenWriter() if dialect == "A" else BinWriter()
        full = nav350.Reflector((1, 1), (1, 1), small)
        for refl in (partial, full, full):
            codec._write_reflector(w2, refl)
        r2 = reader(w2.getvalue())
        assert [codec._read_reflector(r2, i) for i in range(3)] == [partial, full, full]
        assert r2.done()
    # flags of 2: present (any non-zero is), read the general way
    if dialect == "A":
        two = body.replace(b"1 ", b"2 ", 1)
        assert two != body
    else:
        two = b"\x00\x02" + body[2:]
    assert codec._read_reflector(reader(two), 0) == want
    if dialect == "A":
        toks = body.split(b" ")
        toks[11] = b"1FFFF"  # quality, a u16: five hex digits
        with pytest.raises(DecodeError, match=r"reflector 0 quality"):
            codec._read_reflector(reader(b" ".join(toks)), 0)
