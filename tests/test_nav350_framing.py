"""CoLa A/B framer properties: prefixes, chunking, garbage, size limits, dialect detection."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from tests.helpers.nav350_strategies import any_message

from roompose import nav350

dialects = st.sampled_from(["A", "B"])
# Garbage cannot contain STX: an STX is, by definition, the start of a frame.
garbage = st.binary(max_size=40).map(lambda b: b.replace(b"\x02", b""))


def _feed_all(f: nav350.Framer, chunks: list[bytes]) -> list[nav350.Telegram]:
    out: list[nav350.Telegram] = []
    for c in chunks:
        out.extend(f.feed(c))
    return out


@settings(max_examples=150, deadline=None)
@given(msg=any_message, dialect=dialects, detect=st.booleans())
def test_every_strict_prefix_is_incomplete(
    msg: nav350.Message, dialect: str, detect: bool
) -> None:
    raw = nav350.encode(msg, dialect)  # type: ignore[arg-type]
    step = max(1, len(raw) // 60)  # big scan answers: every 60th prefix length suffices
    for n in [*range(0, len(raw), step), len(raw) - 1]:
        f = nav350.Framer(None if detect else dialect)  # type: ignore[arg-type]
        assert f.feed(raw[:n]) == []
        assert f.skipped_bytes == 0 and not f.errors
        assert f.buffered == n
    assert nav350.Framer().feed(raw)[0].raw == raw


@settings(max_examples=60, deadline=None)
@given(msgs=st.lists(any_message, min_size=1, max_size=4), dialect=dialects)
def test_byte_at_a_time_equals_whole(msgs: list[nav350.Message], dialect: str) -> None:
    stream = b"".join(nav350.encode(m, dialect) for m in msgs)  # type: ignore[arg-type]
    whole = nav350.Framer().feed(stream)
    f = nav350.Framer()
    one = _feed_all(f, [stream[i : i + 1] for i in range(len(stream))])
    assert [t.raw for t in one] == [t.raw for t in whole]
    assert [nav350.decode(t) for t in one] == msgs
    assert f.frames == len(msgs) and f.bytes_in == len(stream) and f.buffered == 0


@settings(max_examples=60, deadline=None)
@given(data=st.data(), dialect=dialects)
def test_random_chunking_equals_whole(data: st.DataObject, dialect: str) -> None:
    msgs = data.draw(st.lists(any_message, min_size=1, max_size=5))
    stream = b"".join(nav350.encode(m, dialect) for m in msgs)  # type: ignore[arg-type]
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=12)))
    chunks = [stream[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True)]
    got = _feed_all(nav350.Framer(dialect), chunks)  # type: ignore[arg-type]
    assert [nav350.decode(t) for t in got] == msgs


@settings(max_examples=80, deadline=None)
@given(
    msgs=st.lists(any_message, min_size=1, max_size=4),
    junk=st.lists(garbage, min_size=5, max_size=5),
    dialect=dialects,
)
def test_garbage_between_frames_is_skipped_and_counted(
    msgs: list[nav350.Message], junk: list[bytes], dialect: str
) -> None:
    parts = []
    for i, m in enumerate(msgs):
        parts += [junk[i], nav350.encode(m, dialect)]  # type: ignore[arg-type]
    parts.append(junk[4])
    stream = b"".join(parts)
    # Trailing garbage of a CoLa B stream cannot be judged until a frame start appears.
    f = nav350.Framer(dialect)  # type: ignore[arg-type]
    got = _feed_all(f, [stream[i : i + 7] for i in range(0, len(stream), 7)])
    assert [nav350.decode(t) for t in got] == msgs
    n_junk = sum(len(j) for j in junk[: len(msgs)]) + len(junk[4])
    assert f.skipped_bytes == n_junk
    assert f.resyncs == sum(1 for j in [*junk[: len(msgs)], junk[4]] if j)
    assert not f.errors


def test_dialect_detected_from_first_bytes() -> None:
    a = nav350.Framer()
    a.feed(b"\x00\xff" + nav350.encode(nav350.ErrorAnswer(1), "A"))
    assert a.dialect == "A" and a.skipped_bytes == 2
    b = nav350.Framer()
    assert b.feed(b"\x02\x02\x02") == [] and b.dialect is None
    b.feed(b"\x02\x00\x00\x00\x05sFA\x00\x01" + bytes([0x73 ^ 0x46 ^ 0x41 ^ 0x01]))
    assert b.dialect == "B" and b.frames == 1
    # Stray STX bytes before a CoLa B stream do not make it look like CoLa A.
    c = nav350.Framer()
    (t,) = c.feed(b"\x02\xff\x02\x02x" + nav350.encode(nav350.ErrorAnswer(2), "B"))
    assert c.dialect == "B" and nav350.decode(t) == nav350.ErrorAnswer(2)
    assert c.skipped_bytes == 5


def test_oversized_cola_a_is_not_buffered() -> None:
    f = nav350.Framer("A", max_a=1000)
    f.feed(b"\x02sAN ")
    for _ in range(50):
        f.feed(b"1 " * 100)  # 10 kB without ETX
        assert f.buffered <= 1000 + 200
    f.feed(b"2\x03")  # the end of the oversized frame: discarded
    good = nav350.encode(nav350.ErrorAnswer(5), "A")
    (t,) = f.feed(good)
    assert nav350.decode(t) == nav350.ErrorAnswer(5)
    assert f.oversized == 1
    assert str(f.errors[-1]) == "CoLa A frame exceeds 1000 bytes without ETX"


def test_oversized_cola_b_rejected_at_header() -> None:
    f = nav350.Framer("B", max_b=4096)
    good = nav350.encode(nav350.ErrorAnswer(3), "B")
    out = f.feed(b"\x02\x02\x02\x02\x7f\xff\xff\xff" + good)
    assert [nav350.decode(t) for t in out] == [nav350.ErrorAnswer(3)]
    assert f.oversized == 1 and f.buffered == 0


def test_bad_checksum_then_good_frame_is_found() -> None:
    good = nav350.encode(nav350.WriteAck("NEVACurrLayer"), "B")
    bad = bytearray(nav350.encode(nav350.ErrorAnswer(1), "B"))
    bad[-1] ^= 0xFF
    f = nav350.Framer("B")
    out = f.feed(bytes(bad) + good)
    assert [nav350.decode(t) for t in out] == [nav350.WriteAck("NEVACurrLayer")]
    assert f.bad_checksum == 1


def test_truncated_b_frame_followed_by_new_frames_recovers() -> None:
    # A device that restarts mid-frame: the old length swallows the new frames, then the
    # checksum fails and the framer rescans inside the swallowed span.
    big = nav350.encode(
        nav350.PoseDataAnswer(
            dist=nav350.Channel("DIST1", 1.0, 0.0, 0, 250, 1, np.arange(1440, dtype=np.uint32))
        ),
        "B",
    )
    good = [nav350.encode(nav350.ErrorAnswer(k), "B") for k in range(1, 700)]
    f = nav350.Framer("B")
    assert len(b"".join(good)) > len(big)  # the cut frame's length covers new frames
    out = f.feed(big[:100] + b"".join(good))
    assert [nav350.decode(t) for t in out] == [nav350.ErrorAnswer(k) for k in range(1, 700)]
    assert f.bad_checksum == 1 and f.skipped_bytes == 100


def test_interrupted_cola_a_frame_restarts_at_stx() -> None:
    good = nav350.encode(nav350.ErrorAnswer(4), "A")
    f = nav350.Framer("A")
    out = f.feed(good[:5] + good)
    assert [nav350.decode(t) for t in out] == [nav350.ErrorAnswer(4)]
    assert f.resyncs == 1 and f.skipped_bytes == 5
    assert str(f.errors[-1]) == "CoLa A frame interrupted by STX after 4 bytes"
