"""CoLa A/B framer properties: prefixes, chunking, garbage, size limits, dialect detection."""

from __future__ import annotations

import numpy as np
import pytest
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


@pytest.mark.parametrize("stx", [0, 1, 2, 3])
def test_cola_b_holds_exactly_the_trailing_partial_magic(stx: int) -> None:
    """Garbage ending in 0-3 STX bytes (maybe the start of the next CoLa B magic): the framer
    skips the garbage at once and holds exactly the STX bytes. Catches the trailing-STX count of
    `_next_b` stepping by 2 (it then holds a garbage byte too and counts it only later), which
    the end-of-stream counts of the chunking tests cannot see."""
    f = nav350.Framer("B")
    assert f.feed(b"xyz" + b"\x02" * stx) == []
    assert (f.buffered, f.skipped_bytes, f.resyncs) == (stx, 3, 1)
    (t,) = f.feed(nav350.encode(nav350.ErrorAnswer(2), "B")[stx:])
    assert nav350.decode(t) == nav350.ErrorAnswer(2)
    assert (f.buffered, f.skipped_bytes, f.resyncs) == (0, 3, 1)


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


def _a(code: int) -> bytes:
    return nav350.encode(nav350.ErrorAnswer(code), "A")


def _b(code: int) -> bytes:
    return nav350.encode(nav350.ErrorAnswer(code), "B")


def _discarding_framer() -> nav350.Framer:
    """A CoLa A framer throwing away an oversized frame that has not ended yet."""
    f = nav350.Framer("A", max_a=8)
    assert f.feed(b"\x02sAN " + b"z" * 10) == []
    assert (f.oversized, f.skipped_bytes, f.buffered) == (1, 15, 0)
    return f


def test_cola_a_discarding_restarts_at_the_last_stx_before_an_etx() -> None:
    """While an oversized CoLa A frame is thrown away: junk with no STX is counted in full; a
    new frame starting in the junk (the last STX of it) is framed; a chunk starting with an
    STX keeps its frame; an ETX at the very start ends the discard and frames what follows.
    Catches, in `_next_a`'s discard branch, `skipped_bytes -=`/`=` instead of `+=`, a first
    `find` instead of `rfind` for the STX, `k > 0` for `k >= 0` (the frame at the chunk's start
    thrown away), the discard kept on, `j <= 0` for `j < 0` (the frames after a leading ETX
    lost but the last), and `break` for `continue` after the restart (an oversized restarted
    frame counted a feed late) - none of which the garbage property tests reach."""
    f = _discarding_framer()
    assert f.feed(b"zzz") == [] and (f.skipped_bytes, f.buffered) == (18, 0)
    frame = _a(1)
    assert f.feed(b"yy\x02sX" + b"\x02" + frame[1:3]) == []
    assert (f.skipped_bytes, f.buffered, len(f.errors)) == (23, 3, 1)
    (t,) = f.feed(frame[3:])
    assert nav350.decode(t) == nav350.ErrorAnswer(1)
    assert (f.skipped_bytes, f.buffered, len(f.errors)) == (23, 0, 1)

    g = _discarding_framer()
    assert g.feed(frame[:3]) == [] and (g.skipped_bytes, g.buffered) == (15, 3)
    (t,) = g.feed(frame[3:])
    assert nav350.decode(t) == nav350.ErrorAnswer(1)

    h = _discarding_framer()
    got = h.feed(b"\x03" + _a(1) + _a(2))
    assert [nav350.decode(t) for t in got] == [nav350.ErrorAnswer(1), nav350.ErrorAnswer(2)]
    assert (h.skipped_bytes, h.buffered) == (16, 0)

    # The frame restarted in the junk is oversized itself: counted in the same feed, not the next.
    k = _discarding_framer()
    assert k.feed(b"yy\x02sAN " + b"z" * 10) == []
    assert (k.oversized, k.skipped_bytes, k.buffered) == (2, 32, 0)


def test_cola_b_bad_headers_are_counted_and_the_next_frame_found() -> None:
    """Two zero-length headers, two oversized lengths and two bad checksums, each followed by
    a good frame in the same chunk: every bad frame is counted once, its bytes skipped exactly,
    and the good frame delivered at once. Catches `bad_length`/`oversized`/`bad_checksum`/
    `skipped_bytes` set (`= 1`) or decremented instead of incremented, `break` instead of
    `continue` after a zero length (the good frame waits for the next chunk), the length read
    from 3 bytes (`buf[5:8]`), 5 bytes dropped after an oversized length instead of the magic's
    4 (a frame right after it lost), and `>=` for `>` at the size limit."""
    magic = b"\x02\x02\x02\x02"
    zero = magic + b"\x00\x00\x00\x00"
    f = nav350.Framer("B")
    (t,) = f.feed(zero + zero + _b(1))
    assert nav350.decode(t) == nav350.ErrorAnswer(1)
    assert (f.bad_length, f.skipped_bytes, f.oversized) == (2, 16, 0)
    assert [str(e) for e in f.errors] == ["CoLa B frame with zero payload length"] * 2

    # A length with a non-zero top byte (over the 1 MiB limit), then a frame right after the
    # magic, then a second oversized length whose 4 bytes are garbage once the magic is dropped.
    g = nav350.Framer("B")
    got = g.feed(magic + _b(2) + magic + b"\x7f\xff\xff\xff" + _b(3))
    assert [nav350.decode(t) for t in got] == [nav350.ErrorAnswer(2), nav350.ErrorAnswer(3)]
    assert (g.oversized, g.skipped_bytes, g.bad_checksum) == (2, 12, 0)

    good = _b(4)
    bad = good[:-1] + bytes([good[-1] ^ 0xFF])
    h = nav350.Framer("B")
    (t,) = h.feed(bad + bad + good)
    assert nav350.decode(t) == nav350.ErrorAnswer(4)
    assert (h.bad_checksum, h.skipped_bytes) == (2, 2 * len(bad))

    # The limit is inclusive: a payload of exactly max_b bytes is a frame.
    n = len(good) - 9
    (t,) = nav350.Framer("B", max_b=n).feed(good)
    assert nav350.decode(t) == nav350.ErrorAnswer(4)
    k = nav350.Framer("B", max_b=n - 1)
    assert k.feed(good) == [] and k.oversized == 1


def test_cola_b_checksum_of_an_empty_payload_is_zero() -> None:
    """XOR over no bytes is 0 (the `if not payload` short cut). Catches it returning 1."""
    assert nav350.framing.xor_checksum(b"") == 0
    assert nav350.framing.xor_checksum(b"\x73\x46") == 0x73 ^ 0x46


def test_framer_edges_a_mutation_run_left_open() -> None:
    """Bugs caught (mutants ``make mutate MUTATE=nav350/framing`` left): the dialect not
    detected from exactly two (CoLa A) or four (CoLa B) bytes, a stray STX skipped with the
    frame start behind it, an oversized CoLa A frame ending the chunk's framing (``break`` for
    ``continue``) or set instead of counted, the size limit off by one either way (with and
    without ETX), the interrupting STX searched from the end (one resync for two cuts) or
    missed as a chunk's last byte, an empty CoLa A frame not framed, the error log's length,
    ``frame_one`` ignoring its limits."""
    from roompose.nav350.framing import B_MAGIC, Framer, FramingError, frame_a, frame_b, frame_one

    f = Framer()
    assert f.feed(b"\x02s") == [] and f.dialect == "A"
    f = Framer()
    assert f.feed(B_MAGIC) == [] and f.dialect == "B"
    for chunks in ([b"\x02", b"sRA x\x03"], [b"\x02\x02\x02", frame_b(b"sRA x")[3:]]):
        f = Framer()
        got = [t.payload for c in chunks for t in f.feed(c)]
        assert got == [b"sRA x"], chunks
    # A stray STX right before a CoLa A frame's STX.
    f = Framer()
    assert [t.payload for t in f.feed(b"\x02\x02sRA foo\x03")] == [b"sRA foo"]
    # Oversized frames (max_a = 10) before a good one, in one chunk: every one counted.
    f = Framer("A", max_a=10)
    big = frame_a(b"s" * 11)
    out = f.feed(big + big + frame_a(b"s" * 10))
    assert [t.payload for t in out] == [b"s" * 10] and f.oversized == 2
    # Without ETX: 10 bytes after STX are still a frame in progress, 11 are oversized.
    f = Framer("A", max_a=10)
    assert f.feed(b"\x02" + b"s" * 10) == [] and f.oversized == 0
    assert f.feed(b"s") == [] and f.oversized == 1
    # Two cuts, two resyncs; a cut whose STX is the last byte of a chunk.
    f = Framer("A")
    assert [t.payload for t in f.feed(b"\x02sAB\x02sCD\x02sEF\x03")] == [b"sEF"]
    assert f.resyncs == 2 and len(f.errors) == 2
    f = Framer("A")
    got = [t.payload for c in (b"\x02sAB", b"\x02", b"sCD\x03") for t in f.feed(c)]
    assert got == [b"sCD"]
    # An empty frame is a frame.
    assert [t.payload for t in Framer("A").feed(b"\x02\x03\x02sX\x03")] == [b"", b"sX"]
    # The error log keeps the last 16 by default.
    f = Framer("A")
    f.feed(b"\x02sA" * 20)
    assert f.resyncs == 19 and len(f.errors) == 16
    with pytest.raises(FramingError):
        frame_one(frame_a(b"s" * 20), max_a=10)
    assert frame_one(frame_a(b"s" * 20)).payload == b"s" * 20
