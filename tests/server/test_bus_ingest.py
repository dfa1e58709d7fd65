"""The shared bus ingest (server/ingest.py): what it parses of gliders it does not know yet, and its sinks.

Real threads, the real parser; the items go into the mailbox as a Zenoh callback puts them (tests/server/
test_hostile.py floods it through a real bus).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import wait_for

from server.ingest import MAX_NEW_KEYS, BusIngest, Parsed, Refused, parse
from server.schema import telemetry_key

pytestmark = pytest.mark.timeout(60)
FIXTURE = json.loads((Path(__file__).resolve().parents[1] / "fixtures" / "telemetry.json").read_text())


def payload(glider: str, seq: int) -> bytes:
    return json.dumps({**FIXTURE, "glider": glider, "seq": seq}).encode()


def run(items: list[tuple[str, Any]], per_key: int = 32) -> tuple[list[Any], BusIngest]:
    """Offer ``items`` before the thread starts (one drain sees them all) and collect what reaches a sink."""
    got: list[Any] = []
    ingest = BusIngest([got.extend], per_key=per_key, known=lambda glider: False)
    for key, item in items:
        ingest.mailbox.offer(key, item)
    ingest.start()
    ingest.wake()
    return got, ingest


def test_a_new_gliders_first_records_all_reach_the_readers_in_order() -> None:
    """Of a glider not known yet the newest item is parsed first; it is valid, so the others are parsed too (a
    new vehicle's first records, e.g. the recorder's first rows of its dive, are not dropped)."""
    got, ingest = run([(telemetry_key("ng"), payload("ng", seq)) for seq in range(5)])
    try:
        wait_for(lambda: len(got) == 5, 5.0, "five records")
        assert [p.message.seq for p in got if isinstance(p, Parsed)] == [0, 1, 2, 3, 4]
        assert ingest.mailbox.dropped == 0
    finally:
        ingest.stop()


def test_junk_of_an_unknown_key_costs_one_parse_and_the_rest_is_counted() -> None:
    key = telemetry_key("junky")
    got, ingest = run([(key, b"{junk %d" % i) for i in range(20)])
    try:
        wait_for(lambda: ingest.mailbox.dropped == 19, 5.0, "the other 19 counted as dropped")
        assert len(got) == 1 and isinstance(got[0], Refused) and got[0].raw == b"{junk 19"
    finally:
        ingest.stop()


def test_a_fleet_appearing_at_once_loses_none_of_its_first_records() -> None:
    """More new gliders in one drain than it parses (MAX_NEW_KEYS): the others wait for the next drain."""
    n = 2 * MAX_NEW_KEYS + 7
    items = [(telemetry_key(f"n{i:03d}"), payload(f"n{i:03d}", seq)) for seq in range(3) for i in range(n)]
    got, ingest = run(items)
    try:
        wait_for(lambda: len(got) == 3 * n, 10.0, "every record of every new glider")
        seqs: dict[str, list[int]] = {}
        for p in got:
            seqs.setdefault(p.glider, []).append(p.message.seq)
        assert len(seqs) == n and all(s == [0, 1, 2] for s in seqs.values())
        assert ingest.mailbox.dropped == 0
    finally:
        ingest.stop()


def test_a_sink_that_fails_stops_neither_the_others_nor_the_ingest() -> None:
    got: list[Any] = []

    def broken(batch: list[Any]) -> None:
        raise RuntimeError("a bug in one reader")

    ingest = BusIngest([broken, got.extend]).start()
    try:
        for seq in range(3):
            ingest.mailbox.offer(telemetry_key("ok"), payload("ok", seq))
            ingest.wake()
            wait_for(lambda s=seq: len(got) == s + 1, 5.0, "the record")  # type: ignore[misc]
    finally:
        ingest.stop()


def test_a_vehicles_burst_on_one_key_is_parsed_whole() -> None:
    """A burst (a bridge catching up, a test's loop: 1,000 records before the thread runs) is not cut to a
    flood's share: the per-key bound is for memory (4096), the parse is bounded by its pauses."""
    got, ingest = run([(telemetry_key("bu"), payload("bu", seq)) for seq in range(1000)], per_key=4096)
    try:
        wait_for(lambda: len(got) == 1000, 10.0, "every record of the burst")
        assert [p.message.seq for p in got] == list(range(1000)) and ingest.mailbox.dropped == 0
    finally:
        ingest.stop()


def test_the_mailbox_bounds_its_items_in_all_whatever_the_keys() -> None:
    from server.ingest import KeyedMailbox

    box = KeyedMailbox(per_key=10, max_keys=10, max_items=5)
    for i in range(4):
        box.offer("glider/a/telemetry", i)
    box.offer("glider/b/telemetry", "b0")  # the fifth item
    box.offer("glider/c/telemetry", "c0")  # a new key past the total: kept (it holds less than its share)
    box.offer("glider/a/telemetry", 4)  # past the total, a key over its share: its oldest goes
    assert box.dropped == 1 and len(box) == 6
    assert box.drain() == [("glider/a/telemetry", 1), ("glider/a/telemetry", 2), ("glider/a/telemetry", 3),
                           ("glider/a/telemetry", 4), ("glider/b/telemetry", "b0"), ("glider/c/telemetry", "c0")]


def test_a_flood_of_other_keys_never_costs_a_vehicle_its_records() -> None:
    """The total bound falls on the keys that flood: a glider's records between two drains are all kept (its key
    new after a drain, or holding a few), and the mailbox never holds more than twice the total."""
    from server.ingest import KeyedMailbox

    box = KeyedMailbox(per_key=1000, max_keys=100, max_items=1000)
    for seq in range(5):
        for i in range(400):  # 50 invented ids, 400 junk items between two of the vehicle's records
            box.offer(f"glider/fake-{i % 50}/telemetry", b"{junk")
        box.offer("glider/sg-1/telemetry", seq)
        assert len(box) <= 2 * 1000
    assert [item for key, item in box.drain() if key == "glider/sg-1/telemetry"] == [0, 1, 2, 3, 4]
    for i in range(2000):
        box.offer(f"glider/fake-{i % 50}/telemetry", b"{junk")
    assert len(box) >= 1000
    box.offer("glider/sg-2/telemetry", "new")  # a key first seen after a drain, with the total reached
    assert ("glider/sg-2/telemetry", "new") in box.drain()


REQUIRED = ("seq", "yaw_rad", "wall_time")


@settings(derandomize=True, max_examples=300, deadline=None)
@given(key_glider=st.sampled_from(["sg-001", "b7"]), body_glider=st.sampled_from(["sg-001", "b7"]),
       seq=st.integers(0, 2**31), damage=st.sampled_from(["none", "drop", "list", "bytes", "cut"]),
       junk=st.binary(max_size=64), leaf=st.sampled_from(["telemetry", "event", "x"]))
def test_parse_never_raises_and_refuses_all_but_a_whole_record_of_its_key(
        key_glider: str, body_glider: str, seq: int, damage: str, junk: bytes, leaf: str) -> None:
    """The ingest's parser on fixture records, whole or damaged (a required field dropped or a list in its
    place, random bytes, a payload cut short), on telemetry, event and foreign keys: it returns, never raises,
    and accepts exactly a whole record whose glider is its key's, on a telemetry key (the verdicts from the
    damage done, not from the schema)."""
    doc: dict[str, Any] = {**FIXTURE, "glider": body_glider, "seq": seq}
    if damage == "drop":
        del doc[REQUIRED[seq % len(REQUIRED)]]
    elif damage == "list":
        doc[REQUIRED[seq % len(REQUIRED)]] = [1, 2]
    raw = json.dumps(doc).encode()
    if damage == "bytes":
        raw = junk
    elif damage == "cut":
        raw = raw[: len(raw) // 2]
    key = f"glider/{key_glider}/{leaf}"
    out = parse(key, raw)
    whole = damage == "none" and leaf == "telemetry"
    if whole and body_glider == key_glider:
        assert isinstance(out, Parsed) and out.kind == "telemetry" and out.glider == key_glider
        assert out.message.seq == seq and out.raw == raw.decode()
    elif whole:
        assert isinstance(out, Refused) and out.why == "mismatch" and out.key == key
    else:   # damaged, or a telemetry record on an event key or a key that is not ours
        assert isinstance(out, Refused) and out.why == "malformed" and out.key == key
        assert isinstance(out.detail, str)
