"""``ArgReader.record``: a run of integer fields read in one call gives what reading them one by
one gives, values, position and errors alike, in both dialects (the reflector blocks use it)."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from roompose.errors import DecodeError
from roompose.nav350.wire import ArgReader, BinReader, BinWriter, Record, TokenReader, TokenWriter

_RANGES = {"u8": (0, 0xFF), "u16": (0, 0xFFFF), "u32": (0, 0xFFFFFFFF),
           "i32": (-(1 << 31), (1 << 31) - 1), "i16": (-(1 << 15), (1 << 15) - 1)}


def _one_by_one(r: ArgReader, kinds: tuple[str, ...]) -> tuple[int, ...]:
    return tuple(r.sint(k, f"f{i}") if k[0] == "i" else r.uint(k, f"f{i}") for i, k in enumerate(kinds))


def _reader(dialect: str, data: bytes) -> ArgReader:
    return TokenReader(data) if dialect == "A" else BinReader(data)


@st.composite
def _runs(draw: st.DrawFn) -> tuple[tuple[str, ...], list[int]]:
    kinds = tuple(draw(st.lists(st.sampled_from(sorted(_RANGES)), min_size=1, max_size=12)))
    return kinds, [draw(st.integers(*_RANGES[k])) for k in kinds]


@pytest.mark.parametrize("dialect", ["A", "B"])
@given(run=_runs(), tail=st.booleans())
def test_a_record_reads_what_the_fields_read_one_by_one(dialect: str, run: tuple[tuple[str, ...], list[int]],
                                                         tail: bool) -> None:
    kinds, values = run
    w = TokenWriter() if dialect == "A" else BinWriter()
    for k, v in zip(kinds, values, strict=True):
        (w.sint if k[0] == "i" else w.uint)(k, v)
    if tail:
        w.uint("u16", 0xBEEF)  # a field after the run: the position must end on it
    data = w.getvalue()
    r = _reader(dialect, data)
    assert r.record(Record(kinds), [f"f{i}" for i in range(len(kinds))]) == tuple(values)
    if tail:
        assert r.uint("u16", "tail") == 0xBEEF
    assert r.done()
    r.finish("the run")


@pytest.mark.parametrize(("args", "expected"), [
    (b"+12 -5 1F", (12, -5, 31)),  # decimal signed tokens, as SOPAS tools write them
    (b"c 7ffffffF 0", (12, (1 << 31) - 1, 0)),  # lower-case hex
    (b"FFFFFFFF 80000000 FF", (0xFFFFFFFF, -(1 << 31), 0xFF)),
])
def test_cola_a_records_take_every_token_form_the_fields_take(args: bytes,
                                                               expected: tuple[int, ...]) -> None:
    kinds = ("u32", "i32", "u8")
    rec = Record(kinds)
    assert TokenReader(args).record(rec, ("f0", "f1", "f2")) == expected
    assert _one_by_one(TokenReader(args), kinds) == expected


@pytest.mark.parametrize(("dialect", "args"), [
    ("A", b"1 123456789 2"),  # 9 hex digits for a u32
    ("A", b"1 12"),  # a token missing
    ("A", b"1 XY 2"),  # not hex
    ("A", b"1  2"),  # an empty token
    ("A", b"100 2 3"),  # 3 hex digits for a u8
    ("B", b"\x00\x01\x00\x00\x00"),  # cut inside the second field
])
def test_a_bad_record_fails_as_its_fields_fail(dialect: str, args: bytes) -> None:
    kinds = ("u8", "u32", "u16")
    with pytest.raises(DecodeError) as one:
        _one_by_one(_reader(dialect, args), kinds)
    with pytest.raises(DecodeError) as run:
        _reader(dialect, args).record(Record(kinds), ("f0", "f1", "f2"))
    assert str(run.value) == str(one.value)
