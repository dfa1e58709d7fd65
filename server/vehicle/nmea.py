"""The bridge's serial protocol: NMEA-0183-style sentences ``$PGLD<T>,f1,...*hh\\r\\n`` (docs/bridge.md).

Pure (no I/O, no clocks): :func:`encode` builds one sentence of a message, :func:`decode` checks and parses one
line, :class:`Framer` cuts a byte stream into candidate lines and counts what is not one.

- ``hh`` is the XOR of every byte between ``$`` and ``*``, two **uppercase** hex digits (NMEA 0183): a lower-case
  digit is refused, so that any one-byte corruption of a sentence is detected.
- A sentence is at most :data:`MAX_LEN` = 82 characters, ``$`` and ``\\r\\n`` included (NMEA 0183).
- Every field is a decimal integer in a fixed unit (milli-degrees, millimetres, micrometres, milliseconds,
  millinewtons): a board's firmware never formats floats. The unit is in the field's name; the range of each
  name is in :data:`RANGES`, the same for every sentence that carries it.
- The maker code is ``GLD`` (``$P`` + maker = proprietary, NMEA 0183), so a stock compass's ``$HCHDG`` can share
  the line: a well-formed sentence of another type is :class:`Unknown`, counted apart from garbage.
"""
from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterator
from dataclasses import dataclass
from typing import ClassVar, Literal

MAX_LEN = 82
PREFIX = "PGLD"
U32 = 2**32 - 1

# field name -> (lowest, highest) accepted on the wire. y_g_um reaches beyond the mass's +-5 mm limit on purpose:
# clamping is the board's duty (docs/bridge.md), so the wire must carry an out-of-range command to the board.
RANGES: dict[str, tuple[int, int]] = {
    "seq": (0, U32),
    "cmd_seq": (0, U32),
    "t_ms": (0, U32),
    "yaw_mdeg": (-180_000, 180_000),
    "pitch_mdeg": (-90_000, 90_000),
    "roll_mdeg": (-180_000, 180_000),
    "depth_mm": (-100_000, 12_000_000),
    "buoyancy_mn": (-100_000, 100_000),
    "y_g_um": (-99_999, 99_999),
    "ttl_ms": (0, 60_000),
}
# text fields: name -> the accepted values
CHOICES: dict[str, tuple[str, ...]] = {
    "state": ("CMD", "NEU"),
    "reason": ("TTL", "BUSY"),
}
OPTIONAL = frozenset({"buoyancy_mn"})  # an empty field: the board does not know it

ErrorKind = Literal["garbage", "checksum", "unknown"]


class NmeaError(ValueError):
    """A line that is not a usable sentence; ``kind`` says which counter it goes to (docs/bridge.md)."""

    def __init__(self, kind: ErrorKind, reason: str) -> None:
        super().__init__(reason)
        self.kind: ErrorKind = kind


# --- messages -------------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Attitude:
    """Board -> host, 10 Hz: the attitude sampled at the board's ``t_ms`` (sample ``seq``)."""

    TAG: ClassVar[str] = "ATT"
    seq: int
    t_ms: int
    yaw_mdeg: int
    pitch_mdeg: int
    roll_mdeg: int


@dataclass(frozen=True, slots=True)
class Depth:
    """Board -> host, 10 Hz, same ``seq``/``t_ms`` as the attitude: depth, and net buoyancy where it is known."""

    TAG: ClassVar[str] = "DPT"
    seq: int
    t_ms: int
    depth_mm: int
    buoyancy_mn: int | None


@dataclass(frozen=True, slots=True)
class Status:
    """Board -> host, 10 Hz: the mass's position, the last command applied (0: none) and the board's state."""

    TAG: ClassVar[str] = "STS"
    seq: int
    t_ms: int
    y_g_um: int
    cmd_seq: int
    state: str  # "CMD": following a live command; "NEU": no command or its ttl ran out, the mass goes neutral


@dataclass(frozen=True, slots=True)
class Ack:
    """Board -> host: command ``cmd_seq`` accepted at ``t_ms``; ``y_g_um`` is the target after clamping."""

    TAG: ClassVar[str] = "ACK"
    cmd_seq: int
    t_ms: int
    y_g_um: int


@dataclass(frozen=True, slots=True)
class Nak:
    """Board -> host: command ``cmd_seq`` refused (``reason``: ``TTL`` a zero time-to-live, ``BUSY``)."""

    TAG: ClassVar[str] = "NAK"
    cmd_seq: int
    reason: str


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """Both ways, 1 Hz: the sender is alive; ``t_ms`` is the sender's clock."""

    TAG: ClassVar[str] = "HBT"
    seq: int
    t_ms: int


@dataclass(frozen=True, slots=True)
class Command:
    """Host -> board: hold y_G = ``y_g_um`` for ``ttl_ms`` of the board's clock from arrival, then neutral."""

    TAG: ClassVar[str] = "CMD"
    seq: int
    y_g_um: int
    ttl_ms: int


@dataclass(frozen=True, slots=True)
class Unknown:
    """A well-formed sentence of another talker or type (``$HCHDG,...``): not ours, not garbage."""

    TAG: ClassVar[str] = ""
    name: str


Message = Attitude | Depth | Status | Ack | Nak | Heartbeat | Command
MESSAGES: dict[str, type[Message]] = {
    cls.TAG: cls for cls in (Attitude, Depth, Status, Ack, Nak, Heartbeat, Command)}
_FIELDS: dict[str, tuple[str, ...]] = {tag: tuple(f.name for f in dataclasses.fields(cls))
                                       for tag, cls in MESSAGES.items()}
_INT = re.compile(rb"-?[0-9]{1,10}")
_HEX = b"0123456789ABCDEF"


# --- sentences ------------------------------------------------------------------------------------------------
def checksum(body: bytes) -> int:
    """XOR of every byte of ``body`` (the bytes between ``$`` and ``*``)."""
    x = 0
    for b in body:
        x ^= b
    return x


def frame(body: str) -> bytes:
    """``$body*hh\\r\\n``; ``ValueError`` if it would exceed :data:`MAX_LEN` or ``body`` is not framable ASCII."""
    raw = body.encode("ascii")
    if any(c in b"$*\r\n" for c in raw):
        raise ValueError(f"a sentence body cannot contain $, *, CR or LF: {body!r}")
    line = b"$%s*%02X\r\n" % (raw, checksum(raw))
    if len(line) > MAX_LEN:
        raise ValueError(f"sentence of {len(line)} characters exceeds {MAX_LEN}: {body!r}")
    return line


def _check_field(name: str, value: object) -> str:
    if name in CHOICES:
        if value not in CHOICES[name]:
            raise ValueError(f"{name} must be one of {CHOICES[name]}, got {value!r}")
        return str(value)
    if value is None and name in OPTIONAL:
        return ""
    lo, hi = RANGES[name]
    if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return str(value)


def encode(msg: Message) -> bytes:
    """The sentence of ``msg``; ``ValueError`` naming the field if a value is out of its range."""
    fields = [_check_field(name, getattr(msg, name)) for name in _FIELDS[msg.TAG]]
    return frame(",".join([PREFIX + msg.TAG, *fields]))


def _field(name: str, raw: bytes) -> int | str | None:
    if name in CHOICES:
        text = raw.decode("ascii")
        if text not in CHOICES[name]:
            raise NmeaError("garbage", f"{name}: {text!r} is not one of {CHOICES[name]}")
        return text
    if not raw and name in OPTIONAL:
        return None
    if not _INT.fullmatch(raw) or raw == b"-0" or (len(raw.lstrip(b"-")) > 1 and raw.lstrip(b"-")[0] == 48):
        raise NmeaError("garbage", f"{name}: {raw!r} is not a decimal integer")  # one spelling per value
    value = int(raw)
    lo, hi = RANGES[name]
    if not lo <= value <= hi:
        raise NmeaError("garbage", f"{name}: {value} outside [{lo}, {hi}]")
    return value


def decode(line: bytes) -> Message | Unknown:
    """Check and parse one line (``$...*hh``, with or without its ``\\r\\n``).

    Raises
    ------
    NmeaError
        ``kind="checksum"`` for a checksum that does not match; ``"garbage"`` for anything else that is not a
        well-formed sentence of ours (framing, length, non-ASCII, a field out of range or of the wrong form).
        A well-formed sentence of another type is returned as :class:`Unknown` instead.
    """
    if line.endswith(b"\n"):
        line = line[:-1]
    if line.endswith(b"\r"):
        line = line[:-1]
    if len(line) + 2 > MAX_LEN:
        raise NmeaError("garbage", f"line of {len(line) + 2} characters exceeds {MAX_LEN}")
    if len(line) < 4 or line[0] != 0x24 or line[-3] != 0x2A:  # "$" ... "*hh"
        raise NmeaError("garbage", "not framed as $...*hh")
    body, hh = line[1:-3], line[-2:]
    if hh[0] not in _HEX or hh[1] not in _HEX:
        raise NmeaError("garbage", f"checksum {hh!r} is not two uppercase hex digits")
    if any(c < 0x20 or c > 0x7E or c in b"$*" for c in body):
        raise NmeaError("garbage", "a body byte outside printable ASCII or a stray $ or *")
    if int(hh, 16) != checksum(body):
        raise NmeaError("checksum", f"checksum {hh.decode()} != {checksum(body):02X}")
    parts = body.split(b",")
    name = parts[0].decode("ascii")
    cls = MESSAGES.get(name[len(PREFIX):]) if name.startswith(PREFIX) else None
    if cls is None:
        return Unknown(name)
    names = _FIELDS[cls.TAG]
    if len(parts) - 1 != len(names):
        raise NmeaError("garbage", f"{name} needs {len(names)} fields, got {len(parts) - 1}")
    return cls(*(_field(n, raw) for n, raw in zip(names, parts[1:], strict=True)))  # type: ignore[arg-type]


# --- a byte stream into lines ---------------------------------------------------------------------------------
class Framer:
    """Cuts a byte stream into candidate sentences (``$`` up to ``\\n``) and counts the rest in ``garbage``.

    A ``$`` always starts a new candidate, so a sentence right after a truncated one or after noise is kept; a
    candidate longer than :data:`MAX_LEN` is dropped up to the next ``$``. Each discarded run of bytes (noise
    between sentences, a truncated or an over-long candidate) counts once.
    """

    def __init__(self) -> None:
        self.garbage = 0
        self._buf = bytearray()
        self._in_sentence = False
        self._in_noise = False

    def feed(self, data: bytes) -> Iterator[bytes]:
        """Yield every complete candidate line in ``data`` (ending in ``\\n``), keeping a partial one for later."""
        buf = self._buf
        i, n = 0, len(data)
        while i < n:
            if not self._in_sentence:
                j = data.find(b"$", i)
                if j != i and not self._in_noise:
                    self.garbage += 1
                    self._in_noise = True
                if j < 0:
                    return
                i, self._in_sentence, self._in_noise = j + 1, True, False
                buf[:] = b"$"
                continue
            j_dollar, j_nl = data.find(b"$", i), data.find(b"\n", i)
            end = min(x for x in (j_dollar, j_nl, n) if x >= 0)
            buf += data[i:end]
            i = end
            if len(buf) > MAX_LEN - 1:  # without its "\n"
                self.garbage += 1
                self._in_sentence, self._in_noise = False, True
                continue
            if end == n:
                return
            if end == j_nl:
                i += 1
                self._in_sentence = False
                yield bytes(buf)
            else:  # a "$" inside a candidate: that one was truncated; the new one starts here
                self.garbage += 1
                buf[:] = b""
                self._in_sentence = False
