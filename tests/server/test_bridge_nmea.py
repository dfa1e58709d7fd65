"""server.vehicle.nmea: the bridge's sentences round-trip, fit in 82 characters, and any corruption is caught."""
from __future__ import annotations

import dataclasses

import pytest
from hypothesis import given
from hypothesis import strategies as st

from server.vehicle import nmea


def _value(name: str) -> st.SearchStrategy[object]:
    if name in nmea.CHOICES:
        return st.sampled_from(nmea.CHOICES[name])
    ints = st.integers(*nmea.RANGES[name])
    return st.none() | ints if name in nmea.OPTIONAL else ints


def _message(cls: type) -> st.SearchStrategy[nmea.Message]:
    return st.builds(cls, **{f.name: _value(f.name) for f in dataclasses.fields(cls)})


MESSAGES = st.one_of(*(_message(cls) for cls in nmea.MESSAGES.values()))


def test_checksum_reproduces_the_classic_nmea_example() -> None:
    assert nmea.frame("GPGLL,4916.45,N,12311.12,W,225444,A") == b"$GPGLL,4916.45,N,12311.12,W,225444,A*31\r\n"
    assert nmea.decode(b"$GPGLL,4916.45,N,12311.12,W,225444,A*31\r\n") == nmea.Unknown("GPGLL")


def test_a_known_sentence_decodes_field_for_field() -> None:
    line = nmea.encode(nmea.Attitude(seq=7, t_ms=700, yaw_mdeg=-12345, pitch_mdeg=-26000, roll_mdeg=150))
    assert line == b"$PGLDATT,7,700,-12345,-26000,150*" + line[-4:-2] + b"\r\n"
    assert nmea.decode(line) == nmea.Attitude(7, 700, -12345, -26000, 150)
    assert nmea.decode(nmea.encode(nmea.Depth(1, 2, 3, None))) == nmea.Depth(1, 2, 3, None)


@given(MESSAGES)
def test_encode_decode_is_the_identity_and_fits_82_characters(msg: nmea.Message) -> None:
    line = nmea.encode(msg)
    assert len(line) <= nmea.MAX_LEN
    assert line.startswith(b"$PGLD") and line.endswith(b"\r\n")
    assert nmea.decode(line) == msg
    assert nmea.decode(line.rstrip(b"\r\n")) == msg  # the terminator is optional for decode


@given(MESSAGES, st.data())
def test_any_one_byte_corruption_is_refused(msg: nmea.Message, data: st.DataObject) -> None:
    line = nmea.encode(msg)
    i = data.draw(st.integers(0, len(line) - 3), label="position")  # every byte but the \r\n terminator
    b = data.draw(st.integers(0, 255).filter(lambda b: b != line[i]), label="byte")
    bad = line[:i] + bytes([b]) + line[i + 1:]
    with pytest.raises(nmea.NmeaError):
        got = nmea.decode(bad)
        if isinstance(got, nmea.Unknown):  # a changed type letter may read as a foreign sentence: never ours
            raise nmea.NmeaError("unknown", "foreign")


@given(st.binary(max_size=120))
def test_decode_of_arbitrary_bytes_raises_only_nmea_error(raw: bytes) -> None:
    try:
        nmea.decode(raw)
    except nmea.NmeaError as exc:
        assert exc.kind in ("garbage", "checksum")


def test_out_of_range_values_are_refused_both_ways() -> None:
    with pytest.raises(ValueError, match="yaw_mdeg"):
        nmea.encode(nmea.Attitude(1, 1, 180_001, 0, 0))
    with pytest.raises(ValueError, match="state"):
        nmea.encode(nmea.Status(1, 1, 0, 0, "XYZ"))
    body = "PGLDCMD,1,200,60001"
    with pytest.raises(nmea.NmeaError, match="ttl_ms") as err:
        nmea.decode(nmea.frame(body))
    assert err.value.kind == "garbage"
    for body in ("PGLDCMD,01,200,5", "PGLDCMD,-0,200,5", "PGLDCMD,1,2.5,5", "PGLDCMD,1,200", "PGLDCMD,1,,5"):
        with pytest.raises(nmea.NmeaError):
            nmea.decode(nmea.frame(body))


def test_lower_case_checksum_and_over_long_lines_are_garbage() -> None:
    line = nmea.encode(nmea.Heartbeat(1, 2))
    lower = line[:-4] + line[-4:-2].lower() + b"\r\n"
    if lower != line:
        with pytest.raises(nmea.NmeaError, match="uppercase"):
            nmea.decode(lower)
    with pytest.raises(ValueError, match="exceeds 82"):
        nmea.frame("PGLDXXX," + "1" * 80)
    with pytest.raises(nmea.NmeaError, match="exceeds 82"):
        nmea.decode(b"$" + b"A" * 80 + b"*00\r\n")


def test_framer_keeps_every_sentence_among_noise_and_counts_the_rest() -> None:
    a = nmea.encode(nmea.Heartbeat(1, 10))
    b = nmea.encode(nmea.Heartbeat(2, 20))
    stream = b"noise" + a + b"$PGLDATT,trunc" + b + b"$" + b"X" * 100 + b"\n" + a[:10]
    f = nmea.Framer()
    out = [line for i in range(0, len(stream), 7) for line in f.feed(stream[i:i + 7])]  # any chunking
    assert [nmea.decode(x) for x in out] == [nmea.Heartbeat(1, 10), nmea.Heartbeat(2, 20)]
    assert f.garbage == 3  # the noise, the truncated sentence, the over-long one (the tail is still pending)
    assert list(f.feed(a[10:])) == [a[:-1]]


@given(st.lists(st.binary(max_size=40) | MESSAGES.map(nmea.encode), max_size=30), st.integers(1, 64))
def test_framer_yields_every_sentence_that_follows_a_line_end_whatever_the_chunks(
        parts: list[bytes], chunk: int) -> None:
    """A sentence is kept whatever noise precedes it and however the stream is cut: its own "$" starts a new
    candidate even in the middle of an unfinished one."""
    stream = b"".join(parts)
    f = nmea.Framer()
    got = [line for i in range(0, len(stream), chunk) for line in f.feed(stream[i:i + chunk])]
    decoded = []
    for line in got:
        try:
            decoded.append(nmea.decode(line))
        except nmea.NmeaError:
            pass
    sent = [nmea.decode(p) for p in parts if p.startswith(b"$PGLD") and p.endswith(b"\r\n")
            and _is_sentence(p)]
    ours = [d for d in decoded if not isinstance(d, nmea.Unknown)]
    for msg in sent:  # every valid sentence put in the stream comes out, in order
        assert msg in ours
        ours = ours[ours.index(msg) + 1:]


def _is_sentence(p: bytes) -> bool:
    try:
        return not isinstance(nmea.decode(p), nmea.Unknown)
    except nmea.NmeaError:
        return False
