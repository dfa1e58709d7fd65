"""The bridge's link over real ptys: fuzzed input, the board's duties, no command from the host on stale data."""
from __future__ import annotations

import itertools
import os
import threading
import time
import tty
from pathlib import Path

import numpy as np
import pytest
from nullmodem import NullModem
from support import wait_for

from server.vehicle import nmea
from server.vehicle.board import Board
from server.vehicle.serial_link import SerialLink
from server.vehicle.serial_plant import SerialPlant

pytestmark = pytest.mark.timeout(120)


class Peer:
    """The other end of a link, played by the test through a real :class:`SerialLink`: it records what it gets."""

    def __init__(self, path: str) -> None:
        self.got: list[nmea.Message] = []
        self._lock = threading.Lock()
        self.link = SerialLink(path, on_message=self._on, name="peer").start()
        assert self.link.wait_connected(5.0)

    def _on(self, msg: nmea.Message, _t: float) -> None:
        with self._lock:
            self.got.append(msg)

    def of(self, cls: type) -> list:  # type: ignore[type-arg]
        with self._lock:
            return [m for m in self.got if isinstance(m, cls)]

    def clear(self) -> None:
        with self._lock:
            self.got.clear()

    def close(self) -> None:
        self.link.close()


class RecordingPlant(SerialPlant):
    """The real serial plant, also keeping every sentence it was handed (to check none was lost)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self.seen: list[nmea.Message] = []
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    def _on_message(self, msg: nmea.Message, arrival_s: float) -> None:
        self.seen.append(msg)
        super()._on_message(msg, arrival_s)


# --- 100,000 fuzzed bytes ----------------------------------------------------------------------------------------
def _fuzz(rng: np.random.Generator, n_bytes: int) -> tuple[bytes, list[nmea.Attitude], int]:
    """Noise with valid ATT sentences, bad-checksum copies, truncated and over-long lines mixed in."""
    out, valid, bad = bytearray(), [], 0
    seq = 0
    while len(out) < n_bytes:
        kind = rng.integers(0, 6)
        if kind <= 1:
            out += rng.integers(0, 256, rng.integers(1, 200), dtype=np.uint8).tobytes()
        elif kind == 2:
            seq += 1
            msg = nmea.Attitude(seq=seq, t_ms=seq, yaw_mdeg=int(rng.integers(-180000, 180001)), pitch_mdeg=0,
                                roll_mdeg=0)
            valid.append(msg)
            out += nmea.encode(msg)
        elif kind == 3:
            line = bytearray(nmea.encode(nmea.Heartbeat(int(rng.integers(0, 1000)), 0)))
            line[-3] = ord("0") if line[-3] != ord("0") else ord("1")  # a wrong checksum digit
            bad += 1
            out += line
        elif kind == 4:
            out += nmea.encode(nmea.Heartbeat(1, 2))[: int(rng.integers(2, 20))]  # truncated
        else:
            out += b"$PGLDATT," + b"9" * int(rng.integers(80, 300)) + b"\r\n"  # over-long
    return bytes(out), valid, bad


def test_100k_fuzzed_bytes_never_crash_the_bridge_and_every_valid_sentence_is_used(tmp_path: Path) -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    data, valid, bad = _fuzz(np.random.default_rng(13), 100_000)
    plant = RecordingPlant(path, connect_timeout_s=5.0)
    try:
        view = memoryview(data)
        while view:  # blocking writes: the pty's buffer holds a few kB, the bridge's reader drains it
            n = os.write(master, view[:4096])
            view = view[n:]
        last = nmea.Attitude(seq=10**6, t_ms=10**6, yaw_mdeg=1234, pitch_mdeg=0, roll_mdeg=0)
        os.write(master, nmea.encode(last))
        wait_for(lambda: plant.seen and plant.seen[-1] == last, 20.0, "the last sentence")
        atts = [m for m in plant.seen if isinstance(m, nmea.Attitude)]
        assert atts == [*valid, last], "every valid sentence among the noise reached the plant, in order"
        assert plant.link.reader_alive()
        status = plant.link_status()
        assert status.sentences >= len(valid) + 1
        assert status.bad_checksums >= bad > 0
        assert status.garbage > 100
        assert plant._att == last  # the newest sample is the last one sent
    finally:
        plant.close()
        os.close(master)
        os.close(slave)


# --- the board's duties ----------------------------------------------------------------------------------------
def test_board_clamps_acks_holds_until_the_ttl_then_neutralises_when_the_host_goes_silent(tmp_path: Path) -> None:
    modem = NullModem(tmp_path)
    board = Board(modem.board_path, speed=4.0).start()
    host = Peer(modem.host_path)
    try:
        wait_for(lambda: host.of(nmea.Status), 10.0, "the board's status")
        assert host.of(nmea.Status)[-1].state == "NEU"
        host.link.send(nmea.Command(seq=1, y_g_um=9000, ttl_ms=60_000))  # beyond the +-5 mm limit
        ack = wait_for(lambda: host.of(nmea.Ack), 5.0, "an ack")[0]
        assert (ack.cmd_seq, ack.y_g_um) == (1, 5000), "clamped to the limit"
        host.link.send(nmea.Command(seq=2, y_g_um=2000, ttl_ms=0))
        nak = wait_for(lambda: host.of(nmea.Nak), 5.0, "a nak")[0]
        assert (nak.cmd_seq, nak.reason) == (2, "TTL")
        host.link.send(nmea.Command(seq=3, y_g_um=1000, ttl_ms=2500))  # 1 s away at the servo's 1 mm/s
        reached = wait_for(lambda: [s for s in host.of(nmea.Status) if s.cmd_seq == 3 and s.y_g_um == 1000],
                           10.0, "the mass at 1 mm")[0]
        # the host goes silent: the board holds 1 mm until the ttl (2.5 s of its clock), then goes neutral
        ack3 = next(a for a in host.of(nmea.Ack) if a.cmd_seq == 3)
        neutral = wait_for(lambda: [s for s in host.of(nmea.Status) if s.t_ms > reached.t_ms and s.state == "NEU"],
                           10.0, "neutral after the ttl")[0]
        held = [s for s in host.of(nmea.Status) if reached.t_ms <= s.t_ms < neutral.t_ms]
        assert held and all(s.state == "CMD" and s.y_g_um == 1000 for s in held)
        assert ack3.t_ms + 2500 <= neutral.t_ms < ack3.t_ms + 2500 + 100  # the first tick at or past the ttl
        centred = wait_for(lambda: [s for s in host.of(nmea.Status) if s.t_ms > neutral.t_ms and s.y_g_um == 0],
                           10.0, "the mass at neutral")[0]
        slew = [s.y_g_um for s in host.of(nmea.Status) if neutral.t_ms <= s.t_ms <= centred.t_ms]
        assert all(0 <= b - a <= 100 for a, b in zip(slew[1:], slew, strict=False)), "at the servo's 1 mm/s"
        assert board.neutralised == 1
        hbts = host.of(nmea.Heartbeat)
        assert hbts and all(b.t_ms - a.t_ms == 1000 for a, b in itertools.pairwise(hbts))
    finally:
        host.close()
        board.stop()
        modem.close()


# --- the host: never a command on stale data ---------------------------------------------------------------------
def test_stale_measurements_hold_without_a_command_and_fresh_ones_resume(tmp_path: Path) -> None:
    modem = NullModem(tmp_path)
    board = Peer(modem.board_path)  # the test plays the board, on its own clock
    plant = SerialPlant(modem.host_path, connect_timeout_s=5.0)
    t0 = time.monotonic()
    seq = 0

    def board_ms() -> int:
        return round((time.monotonic() - t0) * 1000.0)

    def sample(age_ms: int = 0) -> nmea.Attitude:
        nonlocal seq
        seq += 1
        msg = nmea.Attitude(seq=seq, t_ms=board_ms() - age_ms, yaw_mdeg=1000, pitch_mdeg=0, roll_mdeg=0)
        board.link.send(msg)
        wait_for(lambda: plant._att == msg, 5.0, "the sample at the host")
        return msg

    try:
        assert plant.measure() is None, "nothing measured yet: hold"
        plant.apply(0.001)
        for _ in range(5):  # fresh samples: one command each
            sample()
            assert plant.measure() is not None
            plant.apply(0.001)
        wait_for(lambda: len(board.of(nmea.Command)) == 5, 5.0, "five commands")
        assert [c.y_g_um for c in board.of(nmea.Command)] == [1000] * 5
        board.clear()
        time.sleep(0.6)  # the board goes silent: its newest sample ages past 0.5 s
        assert plant.measure() is None
        plant.apply(0.002)
        sample(age_ms=700)  # a sample that arrives now but was taken 0.7 s ago by the board's clock is stale too
        assert plant.measure() is None
        plant.apply(0.002)
        wait_for(lambda: len(board.of(nmea.Heartbeat)) == 2, 5.0, "heartbeats in place of commands")
        assert board.of(nmea.Command) == [], "never a command on stale data"
        status = plant.link_status()
        assert status.stale_holds == 2, "the start (nothing yet) and the silence"
        assert status.age_s is not None and status.age_s > 0.5
        assert status.timeouts == 5, "the scripted board acked nothing"
        sample()
        assert plant.measure() is not None, "fresh data resumes"
        plant.apply(0.003)
        assert wait_for(lambda: board.of(nmea.Command), 5.0, "a command again")[0].y_g_um == 3000
    finally:
        plant.close()
        board.close()
        modem.close()
