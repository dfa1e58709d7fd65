"""server.bus: session options from the command line, real Zenoh sessions on loopback, the callback inbox."""
from __future__ import annotations

import argparse
import json
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest
import support
from support import free_port

from server import bus, schema

pytestmark = pytest.mark.timeout(60)


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bus.add_zenoh_arguments(parser)
    return parser.parse_args(list(argv))


def wait_for(cond: Callable[[], Any], timeout_s: float = 5.0) -> Any:
    return support.wait_for(cond, timeout_s)


# --- options --------------------------------------------------------------------------------------------------
def test_defaults_are_a_peer_without_multicast() -> None:
    opts = bus.zenoh_options_from_args(parse())
    assert opts == bus.ZenohOptions()
    conf = json.loads(bus.zenoh_config(opts).get_json("scouting/multicast/enabled"))
    assert conf is False


def test_endpoints_repeat_and_split_on_commas() -> None:
    opts = bus.zenoh_options_from_args(parse(
        "--zenoh-connect", "tcp/127.0.0.1:1", "--zenoh-connect", "tcp/127.0.0.1:2, tcp/127.0.0.1:3",
        "--zenoh-listen", "tcp/127.0.0.1:4", "--zenoh-mode", "client", "--zenoh-scout"))
    assert opts.connect == ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2", "tcp/127.0.0.1:3")
    assert opts.listen == ("tcp/127.0.0.1:4",)
    assert opts.mode == "client" and opts.scout
    conf = bus.zenoh_config(opts)
    assert json.loads(conf.get_json("connect/endpoints")) == list(opts.connect)
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:4"]
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is True


def test_forced_mode_wins(tmp_path) -> None:
    assert bus.zenoh_options_from_args(parse("--zenoh-mode", "client"), mode="router").mode == "router"


def test_config_file_sets_what_the_command_line_leaves_open(tmp_path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7999"] },'
                 ' scouting: { multicast: { enabled: true } } }')
    opts = bus.zenoh_options_from_args(parse("--zenoh-config", str(f)))
    assert opts.mode == "client" and opts.scout and opts.config_file == str(f)
    conf = bus.zenoh_config(opts)
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7999"]
    opts = bus.zenoh_options_from_args(parse("--zenoh-config", str(f), "--zenoh-mode", "peer",
                                             "--zenoh-connect", "tcp/127.0.0.1:1"))
    conf = bus.zenoh_config(opts)
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1"]


def test_config_file_without_scouting_keeps_multicast_off(tmp_path) -> None:
    f = tmp_path / "z.json5"
    f.write_text("{ listen: { endpoints: [\"tcp/127.0.0.1:7998\"] } }")
    opts = bus.zenoh_options_from_args(parse("--zenoh-config", str(f)))
    assert opts.mode == "peer" and not opts.scout
    assert json.loads(bus.zenoh_config(opts).get_json("scouting/multicast/enabled")) is False


@pytest.mark.parametrize("kwargs", [{"mode": "server"}, {"connect": ("127.0.0.1:7447",)}, {"listen": ("",)}])
def test_bad_options_are_refused(kwargs) -> None:
    with pytest.raises(ValueError):
        bus.ZenohOptions(**kwargs)


# --- real sessions on loopback --------------------------------------------------------------------------------
@pytest.fixture
def pair():
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = bus.open_session(bus.ZenohOptions(listen=(ep,)))
    b = bus.open_session(bus.ZenohOptions(connect=(ep,)))
    try:
        assert wait_for(lambda: len(b.info.peers_zid()) == 1)
        yield a, b
    finally:
        b.close()
        a.close()


def ack(glider: str = "bus-test") -> schema.AckEvent:
    return schema.AckEvent(glider=glider, t_s=1.0, wall_time=2.0, cmd_id="c1", ok=True)


def test_json_put_crosses_sessions_and_reaches_the_same_session(pair) -> None:
    a, b = pair
    key = schema.event_key("bus-test")
    got_b: list[bytes] = []
    got_a: list[bytes] = []
    encodings: list[str] = []
    b.declare_subscriber(key, lambda s: (got_b.append(bus.payload_bytes(s)), encodings.append(str(s.encoding))))
    support.wait_matched(a, key)  # b's declaration reached a (before a has a subscriber of its own that matches)
    a.declare_subscriber(key, lambda s: got_a.append(bus.payload_bytes(s)))
    pub = bus.declare_json_publisher(a, key)
    pub.put(ack().model_dump_json())
    bus.put_json(a, key, ack())
    assert wait_for(lambda: len(got_b) == 2 and len(got_a) == 2)
    for raw in got_a + got_b:
        assert schema.EVENT.validate_json(raw) == ack()
    assert encodings == ["application/json"] * 2


def test_query_config_answers_the_model_or_none(pair) -> None:
    a, b = pair
    cfg = schema.VehicleConfig(glider="bus-test", source="sim", dt_s=0.1, horizon=5, mode="auto", w1=1.0, w2=0.1,
                               ref_yaw_rad=0.0, manual_u_m=0.0,
                               estimator=schema.EstimatorConfig(order=5, forgetting=1.0, adapting=True))
    q = a.declare_queryable(schema.config_key("bus-test"),
                            lambda query: query.reply(schema.config_key("bus-test"), cfg.model_dump_json(),
                                                      encoding=bus.JSON))
    querier = b.declare_querier(schema.config_key("bus-test"))  # its matching status: is a queryable known?
    wait_for(lambda: querier.matching_status.matching)
    assert bus.query_config(b, "bus-test", timeout_s=2.0) == cfg
    q.undeclare()
    wait_for(lambda: not querier.matching_status.matching)  # the undeclaration arrived: nobody can answer now
    assert bus.query_config(b, "bus-test", timeout_s=0.5) is None
    querier.undeclare()


def test_router_mode_relays_between_clients() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    with bus.open_session(bus.ZenohOptions(mode="router", listen=(ep,))), \
            bus.open_session(bus.ZenohOptions(mode="client", connect=(ep,))) as c1, \
            bus.open_session(bus.ZenohOptions(mode="client", connect=(ep,))) as c2:
        got: list[bytes] = []
        c2.declare_subscriber(schema.ALL_EVENTS, lambda s: got.append(bus.payload_bytes(s)))
        pub = bus.declare_json_publisher(c1, schema.event_key("bus-test"))
        assert wait_for(lambda: (pub.put(ack().model_dump_json()), bool(got))[1])
        assert schema.EVENT.validate_json(got[0]) == ack()


# --- inbox and rate-limited logging ---------------------------------------------------------------------------
def test_inbox_keeps_order_and_drops_past_capacity() -> None:
    box: bus.Inbox[int] = bus.Inbox(3)
    assert [box.offer(i) for i in range(5)] == [True, True, True, False, False]
    assert box.dropped == 2 and len(box) == 3
    assert box.drain(2) == [0, 1]
    assert box.offer(9)
    assert box.drain() == [2, 9]
    assert box.drain() == []
    made: list[int] = []
    full: bus.Inbox[int] = bus.Inbox(1)
    assert full.offer_from(lambda: made.append(1) or 1)
    assert not full.offer_from(lambda: made.append(2) or 2)
    assert made == [1] and full.dropped == 1 and full.drain() == [1]  # nothing built for a full inbox
    with pytest.raises(ValueError):
        bus.Inbox(0)


def test_inbox_under_concurrent_producers_loses_nothing_it_accepted() -> None:
    box: bus.Inbox[int] = bus.Inbox(500)
    accepted = [0] * 4

    def produce(w: int) -> None:
        for i in range(1000):
            accepted[w] += box.offer(w * 10_000 + i)

    threads = [threading.Thread(target=produce, args=(w,)) for w in range(4)]
    taken: list[int] = []
    for t in threads:
        t.start()
    while any(t.is_alive() for t in threads):
        taken.extend(box.drain(50))
    for t in threads:
        t.join()
    taken.extend(box.drain())
    assert len(taken) == sum(accepted) and sum(accepted) + box.dropped == 4000
    for w in range(4):  # each producer's accepted items stay in its order
        mine = [x for x in taken if x // 10_000 == w]
        assert mine == sorted(mine)


def test_rate_limited_log_suppresses_and_counts(caplog) -> None:
    logger = logging.getLogger("test.ratelimit")
    rl = bus.RateLimitedLog(logger, interval_s=0.2)
    with caplog.at_level(logging.WARNING, logger="test.ratelimit"):
        for _ in range(10):
            rl.warning("flood", "bad command %s", "x")
        rl.warning("other", "another topic")
        time.sleep(0.25)
        rl.warning("flood", "bad command %s", "y")
    msgs = [r.getMessage() for r in caplog.records]
    assert msgs[0] == "bad command x" and msgs[1] == "another topic"
    assert msgs[2] == "bad command y (9 similar suppressed in the last 0.2 s)"
    assert len(msgs) == 3


def test_a_client_started_before_its_router_waits_for_it() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    opened: list = []
    t = threading.Thread(target=lambda: opened.append(bus.open_session(bus.ZenohOptions(mode="client",
                                                                                        connect=(ep,)))))
    t.start()
    time.sleep(0.5)  # orders the start of the router after the client's first tries (it is not a wait)
    assert t.is_alive() and not opened  # it has not given up: the check that matters is that it opens below
    with bus.open_session(bus.ZenohOptions(mode="router", listen=(ep,))) as router:
        t.join(20)
        assert opened, "the client never connected"
        client = opened[0]
        try:
            assert wait_for(lambda: [str(z) for z in client.info.routers_zid()] == [str(router.zid())])
        finally:
            client.close()
