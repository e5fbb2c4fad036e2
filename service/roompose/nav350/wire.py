"""Argument readers and writers for the two CoLa dialects.

Message layouts are written once against the small :class:`ArgReader` / :class:`ArgWriter`
interface; :class:`TokenReader`/:class:`TokenWriter` implement it for CoLa A (space-separated
hex tokens) and :class:`BinReader`/:class:`BinWriter` for CoLa B (big-endian binary). Range
arrays are converted with numpy in one pass, never token by token in Python.
"""

from __future__ import annotations

import functools
import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from roompose.errors import DecodeError

U32Array = NDArray[np.uint32]
U16Array = NDArray[np.uint16]

_WIDTH = {"u8": 1, "u16": 2, "u32": 4, "i8": 1, "i16": 2, "i32": 4}
_MAX_HEX_DIGITS = {"u8": 2, "u16": 4, "u32": 8, "i8": 2, "i16": 4, "i32": 8}
_FMT = {"u8": ">B", "u16": ">H", "u32": ">I", "i8": ">b", "i16": ">h", "i32": ">i"}
_HEX_CHARS = b"0123456789ABCDEFabcdef"

# Hex digit value of every byte; 0xFF = not a hex digit, 0xFE = the token separator.
_HEX_LUT = np.full(256, 0xFF, dtype=np.uint8)
for _i, _c in enumerate(b"0123456789ABCDEF"):
    _HEX_LUT[_c] = _i
for _i, _c in enumerate(b"abcdef"):
    _HEX_LUT[_c] = 10 + _i
_HEX_LUT[0x20] = 0xFE
#: Each byte's digit value, 0x10 for the separator, 0xFF for anything else, as a
#: ``bytes.translate`` table. uint32 sums suffice: a token has at most 8 digits, so a digit
#: is shifted by at most 28 bits and the digits of one token never overlap.
_ARRAY_TABLE = bytes(0x10 if v == 0xFE else int(v) for v in _HEX_LUT)
# Index vector reused by every array parse (a CoLa A telegram is at most 35 kB).
_ARANGE16 = np.arange(1 << 16, dtype=np.uint16)


@dataclass(frozen=True)
class Record:
    """A fixed run of integer fields (``kinds`` in wire order, e.g. ``("u16", "i32")``) that
    :meth:`ArgReader.record` reads in one call: read one by one, the 15 fields of a
    reflector's three blocks were about half of a scan answer's decode in CoLa A (8 reflectors)
    and most of it in CoLa B."""

    kinds: tuple[str, ...]
    #: (index, value) of fields that must hold that value for :meth:`ArgReader.try_record`
    #: to take the run (a reflector's three block flags, all 1: every block present)
    require: tuple[tuple[int, int], ...] = ()
    #: the whole run as one big-endian struct format (CoLa B), and its bytes
    struct_format: str = field(init=False)
    size: int = field(init=False)
    #: the run as CoLa A sends it: plain hex tokens of at most their kind's digits, each
    #: followed by a separator or the end of the telegram
    hex_run: re.Pattern[bytes] = field(init=False)
    #: bits of each signed field, 0 for an unsigned one
    signed_bits: tuple[int, ...] = field(init=False)
    #: the indices of the signed fields
    signed: tuple[int, ...] = field(init=False)
    #: 16 per field, ``int``'s base in one ``map``
    bases: tuple[int, ...] = field(init=False)

    def __post_init__(self) -> None:
        put = functools.partial(object.__setattr__, self)
        put("struct_format", ">" + "".join(_FMT[k][1] for k in self.kinds))
        put("size", sum(_WIDTH[k] for k in self.kinds))
        put("hex_run", re.compile(
            b" ".join(b"([%s]{1,%d})" % (_HEX_CHARS, _MAX_HEX_DIGITS[k]) for k in self.kinds)
            + rb"(?: |\Z)"))
        put("signed_bits", tuple(8 * _WIDTH[k] if k[0] == "i" else 0 for k in self.kinds))
        put("signed", tuple(i for i, k in enumerate(self.kinds) if k[0] == "i"))
        put("bases", (16,) * len(self.kinds))

    def holds_required(self, vals: Sequence[int]) -> bool:
        """Whether the run's values ``vals`` hold every ``require`` value."""
        return all(vals[i] == want for i, want in self.require)


def _read_fields(r: ArgReader, rec: Record, names: Sequence[str]) -> tuple[int, ...]:
    """``rec``'s fields one by one: the path that names the offending field in its error."""
    return tuple(r.sint(k, n) if bits else r.uint(k, n)
                 for k, n, bits in zip(rec.kinds, names, rec.signed_bits, strict=True))


def _read_record(r: ArgReader, rec: Record, names: Sequence[str]) -> tuple[int, ...]:
    """Both readers' ``record``: the run in one piece where ``try_record`` takes it, else
    field by field (which names the offending field)."""
    vals = r.try_record(rec)
    return _read_fields(r, rec, names) if vals is None else vals


class ArgReader(Protocol):
    def uint(self, kind: str, field: str) -> int: ...
    def sint(self, kind: str, field: str) -> int: ...
    def f32(self, field: str) -> float: ...
    def name5(self, field: str) -> str: ...
    def string(self, field: str) -> str: ...
    def array(self, kind: str, n: int, field: str) -> NDArray[np.uint32]: ...
    def record(self, rec: Record, names: Sequence[str]) -> tuple[int, ...]:
        """``rec``'s fields, named ``names`` in errors; the same values and errors as reading
        them one by one with :meth:`uint` / :meth:`sint`."""
        ...
    def try_record(self, rec: Record) -> tuple[int, ...] | None:
        """``rec``'s fields when they are all there in the plain form a device sends and hold
        ``rec.require``'s values, consumed; otherwise None and nothing consumed (the caller
        reads the general way, which names any offending field)."""
        ...
    def rest(self) -> bytes: ...
    def done(self) -> bool: ...
    def finish(self, what: str) -> None: ...


class ArgWriter(Protocol):
    def uint(self, kind: str, value: int) -> None: ...
    def sint(self, kind: str, value: int) -> None: ...
    def f32(self, value: float) -> None: ...
    def name5(self, value: str) -> None: ...
    def string(self, value: str) -> None: ...
    def array(self, kind: str, values: NDArray[np.generic]) -> None: ...
    def raw(self, data: bytes) -> None: ...
    def getvalue(self) -> bytes: ...


def _check_range(kind: str, value: int, signed: bool) -> None:
    bits = _WIDTH[kind] * 8
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    if not lo <= value <= hi:
        raise ValueError(f"{value} does not fit {kind}")


# ---------------------------------------------------------------------------- CoLa A
def parse_hex_array(
    region: bytes, n: int, kind: str, field: str, spaces: NDArray[np.intp] | None = None
) -> U32Array:
    """``n`` space-separated hex tokens → uint32 array, vectorised.

    Each digit is shifted by 4 × (its distance to its token's end); one ``reduceat`` sums the
    digits of every token. No Python loop over the values. ``spaces``: the separators'
    offsets in ``region`` when the caller has them (found once per telegram).
    """
    if n == 0:
        return np.zeros(0, dtype=np.uint32)
    size = len(region)
    # One bytes.translate (a C loop over a 256-entry table) gives every byte's digit value,
    # 0x10 for the separator and 0xFF for anything else: a fraction of the cost of numpy's
    # fancy indexing with uint8 indices.
    d = np.frombuffer(region.translate(_ARRAY_TABLE), dtype=np.uint8)
    if d.max() > 0x10:
        first = int(np.argmax(d == 0xFF))
        bad = region.split(b" ")[int(np.count_nonzero(d[:first] == 0x10))]
        raise DecodeError(f"bad hex token {bad.decode('latin-1')!r} in {field}")
    sp = np.flatnonzero(d == 0x10) if spaces is None else spaces
    if sp.size != n - 1:
        raise DecodeError(f"{field}: expected {n} values, found {sp.size + 1}")
    starts = np.empty(n, dtype=np.intp)
    starts[0] = 0
    starts[1:] = sp + 1
    ends = np.empty(n, dtype=np.intp)
    ends[:-1] = sp
    ends[-1] = size
    lengths = ends - starts
    if lengths.min() == 0:
        raise DecodeError(f"empty token in {field}")
    if lengths.max() > _MAX_HEX_DIGITS[kind]:
        raise DecodeError(f"hex token longer than {kind} in {field}")
    span = np.empty(n, dtype=np.intp)  # bytes of each token plus its separator
    span[:-1] = lengths[:-1] + 1
    span[-1] = lengths[-1]
    # Each byte's distance to its token's last digit, in uint16 that wrap: only its low three
    # bits are used, and 2**16 is a multiple of 8, so the wrap changes none of them, while
    # the arrays are a quarter of intp's size. Separators get -1: their digit value is 0.
    dist = np.repeat(ends.astype(np.uint16), span)
    dist -= _ARANGE16[:size] if size <= _ARANGE16.size else np.arange(size).astype(np.uint16)
    dist -= 1
    # (dist & 7) * 4: a digit's shift (a token has at most 8 digits); a separator's value is
    # 0 whatever it is shifted by.
    dist &= 7
    dist <<= 2
    digits = (d & 0x0F).astype(np.uint32)  # the separator's 0x10 becomes 0
    digits <<= dist
    return np.add.reduceat(digits, starts, dtype=np.uint32)


_DEC_CHARS = b"0123456789"


def _parse_num(tok: bytes, kind: str, signed: bool, field: str) -> int:
    # int() alone would also accept '0x1F', '1_0' or surrounding whitespace: check the
    # characters first (bytes.translate runs in C).
    if not tok:
        raise DecodeError(f"empty token for {field}")
    if tok[0] in b"+-":
        if len(tok) == 1 or tok[1:].translate(None, _DEC_CHARS):
            raise DecodeError(f"bad decimal token {tok.decode('latin-1')!r} for {field}")
        v = int(tok, 10)
        try:
            _check_range(kind, v, signed)
        except ValueError:
            raise DecodeError(f"{field} value {v} out of range for {kind}") from None
        return v
    if tok.translate(None, _HEX_CHARS):
        raise DecodeError(f"bad hex token {tok.decode('latin-1')!r} for {field}")
    if len(tok) > _MAX_HEX_DIGITS[kind]:
        raise DecodeError(f"hex token {tok.decode('latin-1')!r} too long for {kind} {field}")
    v = int(tok, 16)
    if signed:
        bits = _WIDTH[kind] * 8
        if v >= 1 << (bits - 1):
            v -= 1 << bits
    return v


class TokenReader:
    """CoLa A arguments: ``args`` is everything after the command name's separating space."""

    def __init__(self, args: bytes) -> None:
        self._data = args
        self._pos = 0
        self._spaces: NDArray[np.intp] | None = None

    def _next(self, field: str) -> bytes:
        if self._pos >= len(self._data):
            raise DecodeError(f"missing token for {field}")
        j = self._data.find(b" ", self._pos)
        if j < 0:
            j = len(self._data)
        tok = self._data[self._pos : j]
        self._pos = j + 1
        return tok

    def _plain_hex(self, kind: str) -> bytes | None:
        """The next token when it is plain hex of at most ``kind``'s digits (the form a
        device sends, and the one path that costs: a reflector is ~17 of them), consumed;
        None leaves it for the general, error-reporting path."""
        data = self._data
        pos = self._pos
        j = data.find(b" ", pos)
        if j < 0:
            j = len(data)
        if not 0 < j - pos <= _MAX_HEX_DIGITS[kind]:
            return None
        tok = data[pos:j]
        if tok.translate(None, _HEX_CHARS):
            return None
        self._pos = j + 1
        return tok

    def uint(self, kind: str, field: str) -> int:
        tok = self._plain_hex(kind)
        if tok is not None:
            return int(tok, 16)
        return _parse_num(self._next(field), kind, False, field)

    def sint(self, kind: str, field: str) -> int:
        tok = self._plain_hex(kind)
        if tok is not None:
            v = int(tok, 16)
            bits = _WIDTH[kind] * 8
            return v - (1 << bits) if v >= 1 << (bits - 1) else v
        return _parse_num(self._next(field), kind, True, field)

    def f32(self, field: str) -> float:
        tok = self._next(field)
        if not tok or tok.translate(None, _HEX_CHARS):
            raise DecodeError(f"bad hex token {tok.decode('latin-1')!r} for {field}")
        if len(tok) > 8:
            raise DecodeError(f"hex token {tok.decode('latin-1')!r} too long for float {field}")
        # 1 to 8 hex digits, checked above: neither the decode nor fromhex can fail.
        raw = bytes.fromhex(tok.decode("ascii").zfill(8))
        return float(struct.unpack(">f", raw)[0])

    def name5(self, field: str) -> str:
        return self._next(field).decode("latin-1")

    def string(self, field: str) -> str:
        n = self.uint("u16", f"{field} length")
        # A string may contain spaces: take exactly n bytes after the length token.
        end = self._pos + n
        if end > len(self._data):
            raise DecodeError(f"{field} length {n} exceeds the telegram")
        s = self._data[self._pos : end]
        self._pos = end + 1
        return s.decode("latin-1")

    def array(self, kind: str, n: int, field: str) -> U32Array:
        if n == 0:
            return np.zeros(0, dtype=np.uint32)
        data = self._data
        start = self._pos
        if self._spaces is None:
            # Every separator position, found once per telegram in C.
            self._spaces = np.flatnonzero(np.frombuffer(data, dtype=np.uint8) == 0x20)
        sp = self._spaces
        k = int(np.searchsorted(sp, start))  # first separator at or after start
        left = sp.size - k + 1 if start < len(data) else 0
        if n > left:
            raise DecodeError(f"count {n} of {field} exceeds the telegram ({left} tokens left)")
        end = int(sp[k + n - 1]) if k + n - 1 < sp.size else len(data)
        self._pos = end + 1
        return parse_hex_array(data[start:end], n, kind, field, sp[k : k + n - 1] - start)

    def record(self, rec: Record, names: Sequence[str]) -> tuple[int, ...]:
        return _read_record(self, rec, names)

    def try_record(self, rec: Record) -> tuple[int, ...] | None:
        # One regular-expression match checks the whole run when every token is plain hex
        # that fits its kind (what a device sends).
        m = rec.hex_run.match(self._data, self._pos)
        if m is None:
            return None
        vals = list(map(int, m.groups(), rec.bases))
        if rec.require and not rec.holds_required(vals):
            return None
        self._pos = m.end() if m.end() < len(self._data) else len(self._data) + 1
        for i in rec.signed:
            bits = rec.signed_bits[i]
            if vals[i] >= 1 << (bits - 1):
                vals[i] -= 1 << bits
        return tuple(vals)

    def rest(self) -> bytes:
        r = self._data[self._pos :]
        self._pos = len(self._data) + 1
        return r

    def done(self) -> bool:
        return self._pos >= len(self._data)

    def finish(self, what: str) -> None:
        if self._pos < len(self._data):
            left = self._data[self._pos :].count(b" ") + 1
            raise DecodeError(f"{left} unexpected trailing tokens after {what}")


def _hex_u(v: int) -> bytes:
    return b"%X" % v


class TokenWriter:
    """CoLa A arguments. ``decimal_signed`` writes signed values as ``+n``/``-n`` (the
    host → device form); otherwise two's complement hex (the device → host form)."""

    def __init__(self, *, decimal_signed: bool = False) -> None:
        self._toks: list[bytes] = []
        self._decimal_signed = decimal_signed

    def uint(self, kind: str, value: int) -> None:
        _check_range(kind, value, False)
        self._toks.append(_hex_u(value))

    def sint(self, kind: str, value: int) -> None:
        _check_range(kind, value, True)
        if self._decimal_signed:
            self._toks.append(b"%+d" % value)
        else:
            self._toks.append(_hex_u(value & ((1 << (_WIDTH[kind] * 8)) - 1)))

    def f32(self, value: float) -> None:
        self._toks.append(struct.pack(">f", value).hex().upper().encode())

    def name5(self, value: str) -> None:
        self._toks.append(value.encode("latin-1"))

    def string(self, value: str) -> None:
        b = value.encode("latin-1")
        self._toks.append(_hex_u(len(b)))
        self._toks.append(b)

    def array(self, kind: str, values: NDArray[np.generic]) -> None:
        if values.size == 0:
            return
        # '%X' over a joined format string runs in C; far faster than per-value f-strings.
        v = values.astype(np.int64)
        if int(v.min()) < 0 or int(v.max()) >= 1 << (_WIDTH[kind] * 8):
            raise ValueError(f"array values do not fit {kind}")
        fmt = " ".join(["%X"] * v.size)
        self._toks.append((fmt % tuple(v.tolist())).encode("ascii"))

    def raw(self, data: bytes) -> None:
        if data:
            self._toks.append(data)

    def getvalue(self) -> bytes:
        return b" ".join(self._toks)


# ---------------------------------------------------------------------------- CoLa B
_NP = {"u8": ">u1", "u16": ">u2", "u32": ">u4"}


class BinReader:
    def __init__(self, args: bytes) -> None:
        self._data = args
        self._pos = 0

    def _take(self, n: int, field: str) -> int:
        p = self._pos
        if p + n > len(self._data):
            raise DecodeError(
                f"telegram too short for {field}: need {n} bytes at offset {p}, "
                f"{max(len(self._data) - p, 0)} left"
            )
        self._pos = p + n
        return p

    def uint(self, kind: str, field: str) -> int:
        p = self._take(_WIDTH[kind], field)
        return int(struct.unpack_from(_FMT[kind], self._data, p)[0])

    def sint(self, kind: str, field: str) -> int:
        p = self._take(_WIDTH[kind], field)
        return int(struct.unpack_from(_FMT["i" + kind[1:]], self._data, p)[0])

    def f32(self, field: str) -> float:
        p = self._take(4, field)
        return float(struct.unpack_from(">f", self._data, p)[0])

    def name5(self, field: str) -> str:
        p = self._take(5, field)
        return self._data[p : p + 5].decode("latin-1")

    def string(self, field: str) -> str:
        n = self.uint("u16", f"{field} length")
        p = self._take(n, field)
        return self._data[p : p + n].decode("latin-1")

    def array(self, kind: str, n: int, field: str) -> U32Array:
        w = _WIDTH[kind]
        left = len(self._data) - self._pos
        if n * w > left:
            raise DecodeError(f"count {n} of {field} exceeds the telegram ({left} bytes left)")
        p = self._take(n * w, field)
        return np.frombuffer(self._data, dtype=_NP[kind], count=n, offset=p).astype(np.uint32)

    def record(self, rec: Record, names: Sequence[str]) -> tuple[int, ...]:
        return _read_record(self, rec, names)  # a run cut off: its first missing field is named

    def try_record(self, rec: Record) -> tuple[int, ...] | None:
        p = self._pos
        if p + rec.size > len(self._data):
            return None
        vals: tuple[int, ...] = struct.unpack_from(rec.struct_format, self._data, p)
        if rec.require and not rec.holds_required(vals):
            return None
        self._pos = p + rec.size
        return vals

    def rest(self) -> bytes:
        r = self._data[self._pos :]
        self._pos = len(self._data)
        return r

    def done(self) -> bool:
        return self._pos >= len(self._data)

    def finish(self, what: str) -> None:
        left = len(self._data) - self._pos
        if left > 0:
            raise DecodeError(f"{left} unexpected trailing bytes after {what}")


class BinWriter:
    def __init__(self) -> None:
        self._parts: list[bytes] = []

    def uint(self, kind: str, value: int) -> None:
        _check_range(kind, value, False)
        self._parts.append(struct.pack(_FMT[kind], value))

    def sint(self, kind: str, value: int) -> None:
        _check_range(kind, value, True)
        self._parts.append(struct.pack(_FMT["i" + kind[1:]], value))

    def f32(self, value: float) -> None:
        self._parts.append(struct.pack(">f", value))

    def name5(self, value: str) -> None:
        b = value.encode("latin-1")
        if len(b) != 5:
            raise ValueError(f"channel name {value!r} is not 5 bytes")
        self._parts.append(b)

    def string(self, value: str) -> None:
        b = value.encode("latin-1")
        self._parts.append(struct.pack(">H", len(b)) + b)

    def array(self, kind: str, values: NDArray[np.generic]) -> None:
        v = values.astype(np.int64)
        if v.size and (int(v.min()) < 0 or int(v.max()) >= 1 << (_WIDTH[kind] * 8)):
            raise ValueError(f"array values do not fit {kind}")
        self._parts.append(v.astype(_NP[kind]).tobytes())

    def raw(self, data: bytes) -> None:
        self._parts.append(data)

    def getvalue(self) -> bytes:
        return b"".join(self._parts)
