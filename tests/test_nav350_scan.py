"""nav350.scan: device units → SI, value by value, against hand-computed figures.

Written for the survivors of the first ``make mutate`` run over nav350/ (docs/testing.md):
the codec tests decoded these messages but never checked every converted number.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from roompose import nav350
from roompose.errors import DecodeError, FramingError
from roompose.nav350.framing import Framer
from roompose.nav350.messages import (
    Channel,
    LandmarkData,
    PoseData,
    PoseDataAnswer,
    PoseOptData,
    Reflector,
    ReflectorOptData,
    ScanDataTelegram,
)
from roompose.nav350.scan import mdeg_to_rad


def _ch(name: str, data: list[int], *, factor: float = 1.0, offset: float = 0.0,
        start: int = 0, res: int = 250, ts: int = 1000) -> Channel:
    return Channel(name, factor, offset, start, res, ts, np.array(data, dtype=np.uint32))


@pytest.mark.parametrize(("mdeg", "rad"), [
    (0, 0.0), (90_000, math.pi / 2), (180_000, math.pi), (180_001, -math.radians(179.999)),
    (270_000, -math.pi / 2), (359_999, -math.radians(0.001)), (360_000, 0.0),
    (360_001, math.radians(0.001)), (-90_000, -math.pi / 2), (540_000, math.pi),
])
def test_mdeg_wraps_to_minus_pi_exclusive_pi_inclusive(mdeg: int, rad: float) -> None:
    assert mdeg_to_rad(mdeg) == pytest.approx(rad, abs=1e-12)


def test_ranges_scale_offset_and_no_return() -> None:
    # 1000 units × 2 + 10 = 2010 mm; 0 stays "no return" whatever the scale.
    ans = PoseDataAnswer(dist=_ch("DIST1", [1000, 0, 1], factor=2.0, offset=10.0))
    r = nav350.to_scan(ans).ranges
    assert r[0] == pytest.approx(2.010) and math.isnan(r[1]) and r[2] == pytest.approx(0.012)
    # Offset alone, and factor alone, each apply.
    assert nav350.to_scan(PoseDataAnswer(dist=_ch("DIST1", [500], offset=4.0))).ranges[0] == (
        pytest.approx(0.504))
    assert nav350.to_scan(PoseDataAnswer(dist=_ch("DIST1", [500], factor=0.5))).ranges[0] == (
        pytest.approx(0.25))
    plain = nav350.to_scan(PoseDataAnswer(dist=_ch("DIST1", [1234])))
    assert plain.ranges.dtype == np.float64 and plain.ranges[0] == pytest.approx(1.234)


def test_nav_scan_geometry_and_timing() -> None:
    ans = PoseDataAnswer(dist=_ch("DIST1", [5000] * 4, start=350_000, res=500, ts=77),
                         rssi=_ch("RSSI1", [9, 8, 7, 6]))
    s = nav350.to_scan(ans)
    assert s.angle_start == pytest.approx(-math.radians(10.0))
    assert s.angle_step == pytest.approx(math.radians(0.5))
    assert s.stamp_ms == 77
    assert s.time_increment == pytest.approx(0.125 * 0.5 / 360.0)
    np.testing.assert_array_equal(s.rssi, [9.0, 8.0, 7.0, 6.0])
    # An RSSI channel of another length cannot be matched beam by beam: dropped.
    odd = PoseDataAnswer(dist=_ch("DIST1", [5000] * 4), rssi=_ch("RSSI1", [1, 2]))
    assert nav350.to_scan(odd).rssi is None
    assert s.device_pose is None and s.reflectors == ()
    with pytest.raises(DecodeError) as ei:
        nav350.to_scan(PoseDataAnswer(dist=_ch("DIST1", [])))
    assert str(ei.value) == "DIST1 channel holds no values"
    assert (s.range_min, s.range_max) == (0.5, 250.0)  # the NAV-350 data sheet's reach


def test_reflectors_polar_cartesian_and_optional_data() -> None:
    opt = ReflectorOptData(local_id=3, global_id=41, type=1, subtype=2, quality=87, timestamp=5,
                           size=80, hit_count=9, mean_echo=100, start_index=10, end_index=12)
    refl = (
        Reflector(cartesian=(1500, -2500), polar=None, opt=opt),
        Reflector(cartesian=None, polar=(2000, 90_000), opt=None),
        Reflector(cartesian=(7, 8), polar=(1000, 180_000), opt=None),  # polar wins
        Reflector(cartesian=None, polar=None, opt=None),
    )
    ans = PoseDataAnswer(dist=_ch("DIST1", [1000]), landmarks=LandmarkData(0, refl))
    a, b, c, d = nav350.to_scan(ans).reflectors
    assert (a.x, a.y, a.distance, a.bearing) == (pytest.approx(1.5), pytest.approx(-2.5), None, None)
    assert (a.global_id, a.local_id, a.quality) == (41, 3, 87) and a.size == pytest.approx(0.08)
    assert (b.x, b.y) == (pytest.approx(0.0, abs=1e-12), pytest.approx(2.0))
    assert (b.distance, b.bearing) == (pytest.approx(2.0), pytest.approx(math.pi / 2))
    assert (b.global_id, b.local_id, b.quality, b.size) == (None, None, None, None)
    assert (c.x, c.y) == (pytest.approx(-1.0), pytest.approx(0.0, abs=1e-12))
    assert (d.x, d.y, d.distance, d.bearing) == (None, None, None, None)


def _lmd(channels16: tuple[Channel, ...], channels8: tuple[Channel, ...] = (), *,
         freq: int = 2500, t_us: int = 123_456_789) -> ScanDataTelegram:
    return ScanDataTelegram(
        version=1, device_number=1, serial_number=1, device_status=0, telegram_counter=1,
        scan_counter=1, time_since_start_us=t_us, time_of_transmission_us=t_us + 10,
        input_status=0, output_status=0, reserved=0, scan_frequency=freq,
        measurement_frequency=0, channels16=channels16, channels8=channels8,
    )


def test_lmd_scan_units() -> None:
    # LMS1xx: angles in 1/10000 deg, 25 Hz (2500 in 1/100 Hz), ranges × scale factor in mm.
    dist = _ch("DIST1", [1000, 0, 2000], factor=2.0, start=-450_000, res=5000, ts=0)
    rssi = _ch("RSSI1", [10, 20, 30], start=-450_000, res=5000, ts=0)
    s = nav350.to_scan(_lmd((dist,), (rssi,)))
    assert s.angle_start == pytest.approx(-math.radians(45.0))
    assert s.angle_step == pytest.approx(math.radians(0.5))
    assert s.stamp_ms == 123_456
    assert s.time_increment == pytest.approx((1 / 25.0) * 0.5 / 360.0)
    assert s.ranges[0] == pytest.approx(2.0) and math.isnan(s.ranges[1])
    assert s.ranges[2] == pytest.approx(4.0)
    np.testing.assert_array_equal(s.rssi, [10.0, 20.0, 30.0])
    assert (s.range_min, s.range_max) == (0.05, 80.0)
    # A start angle past 180° wraps; a frequency of 0 gives no beam timing.
    wrapped = nav350.to_scan(_lmd((_ch("DIST1", [1], start=2_700_000, res=10_000, ts=0),), freq=0))
    assert wrapped.angle_start == pytest.approx(-math.pi / 2) and wrapped.time_increment == 0.0
    # RSSI as a 16-bit channel is found too; one of another length is dropped.
    s16 = nav350.to_scan(_lmd((dist, rssi)))
    np.testing.assert_array_equal(s16.rssi, [10.0, 20.0, 30.0])
    short = nav350.to_scan(_lmd((dist,), (_ch("RSSI1", [1], ts=0),)))
    assert short.rssi is None
    with pytest.raises(DecodeError) as ei:
        nav350.to_scan(_lmd((rssi,)))
    assert str(ei.value) == "sSN LMDscandata has no DIST1 channel"


def test_frame_one_refuses_trailing_bytes() -> None:
    raw = nav350.encode(nav350.ErrorAnswer(1), "A")
    assert nav350.frame_one(raw).dialect == "A"
    # A second telegram, or the start of one, after the first.
    for extra in (raw, raw[:4]):
        with pytest.raises(FramingError) as ei:
            nav350.frame_one(raw + extra)
        assert str(ei.value) == "trailing bytes after the telegram"


def test_device_pose_every_field() -> None:
    ans = PoseDataAnswer(
        pose=PoseData(-1500, 2250, 270_000),
        pose_opt=PoseOptData(output_mode=1, timestamp=4242, mean_dev=12, nav_mode=2,
                             info_state=0, quant_used_reflectors=5),
        dist=_ch("DIST1", [1000]),
    )
    dp = nav350.to_scan(ans).device_pose
    assert dp is not None
    assert (dp.x, dp.y, dp.theta) == (pytest.approx(-1.5), pytest.approx(2.25),
                                      pytest.approx(-math.pi / 2))
    assert (dp.reflectors_used, dp.nav_mode, dp.timestamp_ms) == (5, 2, 4242)
    assert dp.mean_deviation == pytest.approx(0.012)
    bare = nav350.to_scan(PoseDataAnswer(pose=PoseData(1, 2, 0), dist=_ch("DIST1", [1]))).device_pose
    assert bare is not None
    assert (bare.reflectors_used, bare.mean_deviation, bare.nav_mode, bare.timestamp_ms) == (
        None, None, None, None)


def test_cola_a_framer_counts_every_byte_it_throws_away() -> None:
    """Exact counters over one byte stream (max_a = 10): a payload of 10 bytes is a frame, 11
    is oversized; a frame cut by a new STX, an oversized frame without ETX (thrown away up to
    its ETX), and garbage are each counted to the byte."""
    stx, etx = b"\x02", b"\x03"
    f = Framer("A", max_a=10)
    ok = stx + b"sFA 123456" + etx  # payload of exactly 10 bytes
    stream = (
        b"zz"  # 2 bytes of garbage: one resync
        + ok
        + stx + b"sFA 1234567" + etx  # 11 bytes: oversized, 13 bytes skipped
        + stx + b"sAB" + ok  # cut by the next STX after 3 bytes: 4 bytes skipped
    )
    out = f.feed(stream)
    assert [t.payload for t in out] == [b"sFA 123456", b"sFA 123456"]
    assert f.counters() == {"frames": 2, "bytes_in": len(stream), "skipped_bytes": 19,
                            "resyncs": 3, "bad_checksum": 0, "oversized": 1, "bad_length": 0}
    # No ETX within max_a: thrown away (13 bytes), and so is the rest up to its ETX (4).
    assert f.feed(stx + b"sFA 12345678") == []
    assert (f.oversized, f.skipped_bytes, f.buffered) == (2, 32, 0)
    assert f.feed(b"abc" + etx + ok) == [out[0]]
    assert (f.frames, f.skipped_bytes, f.resyncs) == (3, 36, 4)
    # reset() drops a partial telegram and keeps the counters.
    assert f.feed(stx + b"sF") == [] and f.buffered == 3
    before = f.counters()
    f.reset()
    assert f.buffered == 0 and f.counters() == before
    assert f.feed(ok) == [out[0]]


def test_lmd_scan_lowest_frequency_still_times_the_beams() -> None:
    """Mutation survivor: ``scan_frequency > 1`` for ``> 0`` passed, since only 0 and 2500 were
    tried. 1 (0.01 Hz, the smallest the field can say) is a frequency, not "unknown"."""
    s = nav350.to_scan(_lmd((_ch("DIST1", [1], res=5000, ts=0),), freq=1))
    assert s.time_increment == pytest.approx(100.0 * 0.5 / 360.0)


def test_reset_starts_a_new_resync_count_for_garbage() -> None:
    """Mutation survivor: ``reset()`` leaving the framer "in garbage" passed. Garbage after a
    reset (a reconnect) is a new hunt for a frame start and must count as one more resync."""
    ok = b"\x02sFA 1\x03"
    f = Framer("A")
    assert f.feed(b"zz") == [] and (f.resyncs, f.skipped_bytes) == (1, 2)
    f.reset()
    assert f.feed(b"yy" + ok)[0].payload == b"sFA 1"
    assert (f.resyncs, f.skipped_bytes, f.frames) == (2, 4, 1)


def test_offset_of_exactly_one_is_applied() -> None:
    """Mutation survivor: ``scale_offset != 1.0`` for ``!= 0.0`` passed (only offset 4 was
    tried). With factor 1, an offset of exactly 1 mm must still be added."""
    r = nav350.to_scan(PoseDataAnswer(dist=_ch("DIST1", [1000], offset=1.0))).ranges
    assert r[0] == pytest.approx(1.001)


def test_a_message_without_scan_is_named_in_the_refusal() -> None:
    """Mutation survivors: the "carries no scan" error with no text, or naming ``NoneType``."""
    with pytest.raises(DecodeError) as ei:
        nav350.to_scan(nav350.ErrorAnswer(1))  # type: ignore[arg-type]
    assert str(ei.value) == "ErrorAnswer carries no scan"
