"""``glider sim`` and ``glider router`` as real processes; this test process is the operator on the bus.

Loopback endpoints on free ports, multicast scouting off (the default of server.bus).
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
import support
import zenoh
from support import free_port

from server import bus, schema

pytestmark = pytest.mark.timeout(120)

DT_S = 0.1


def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def wait_for(cond: Callable[[], Any], timeout_s: float = 30.0) -> Any:
    return support.wait_for(cond, timeout_s)


@contextmanager
def glider(*args: str) -> Iterator[subprocess.Popen]:
    """``glider ARGS`` in its own process group, stopped with SIGTERM; a clean stop is exit 0 (the handlers of
    server.cli.stop_on_signals), never death by the signal."""
    proc = subprocess.Popen([sys.executable, "-m", "server", "--log-level", "WARNING", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            out, _ = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, _ = proc.communicate()
        assert proc.returncode == 0, out


class Operator:
    """A session in this process that collects telemetry and events of every glider."""

    def __init__(self, opts: bus.ZenohOptions) -> None:
        self.session = bus.open_session(opts)
        self.telemetry: list[schema.Telemetry] = []
        self.recv_wall: list[float] = []
        self.events: list = []
        self._lock = threading.Lock()
        self.session.declare_subscriber(schema.ALL_TELEMETRY, self._tel)
        self.session.declare_subscriber(schema.ALL_EVENTS, self._ev)

    def _tel(self, sample) -> None:
        rec = schema.Telemetry.model_validate_json(bus.payload_bytes(sample))
        with self._lock:
            self.telemetry.append(rec)
            self.recv_wall.append(time.time())

    def _ev(self, sample) -> None:
        ev = schema.EVENT.validate_json(bus.payload_bytes(sample))
        with self._lock:
            self.events.append(ev)

    def records(self, glider: str) -> list[schema.Telemetry]:
        with self._lock:
            return [r for r in self.telemetry if r.glider == glider]

    def ack(self, cmd_id: str) -> schema.AckEvent | None:
        with self._lock:
            return next((e for e in self.events if isinstance(e, schema.AckEvent) and e.cmd_id == cmd_id), None)

    def alive(self) -> set[str]:
        return {schema.glider_of_key(str(r.ok.key_expr))
                for r in self.session.liveliness().get(schema.ALL_ALIVE, timeout=2.0) if r.ok is not None}

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def operator_for():
    ops: list[Operator] = []

    def make(opts: bus.ZenohOptions) -> Operator:
        ops.append(Operator(opts))
        return ops[-1]

    yield make
    for op in ops:
        op.close()


def assert_gapless(recs: list[schema.Telemetry]) -> None:
    seqs = [r.seq for r in recs]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "seq gaps or reordering"


def test_a_sim_process_publishes_every_record_in_order_and_obeys_a_weights_command(operator_for) -> None:
    ep = endpoint()
    with glider("sim", "--id", "proc-1", "--zenoh-listen", ep):
        op = operator_for(bus.ZenohOptions(connect=(ep,)))
        assert wait_for(lambda: len(op.records("proc-1")) >= 5), "no telemetry from the sim process"
        assert op.alive() == {"proc-1"}
        n0 = len(op.records("proc-1"))
        assert wait_for(lambda: len(op.records("proc-1")) >= n0 + 20), "the records stopped"  # (its rate: bench/)
        recs = op.records("proc-1")
        assert_gapless(recs)
        new = recs[n0:]
        assert np.allclose(np.diff([r.t_s for r in new]), DT_S)
        assert np.all(np.diff([r.wall_time for r in new]) > 0.0)
        old_w = (recs[-1].w1, recs[-1].w2)
        op.session.put(schema.cmd_key("proc-1"), json.dumps({"type": "weights", "id": "rt-1", "w1": 3.0,
                                                              "w2": 0.3}))
        assert wait_for(lambda: op.ack("rt-1") is not None, 5.0), "no ack"
        ack = op.ack("rt-1")
        assert ack.ok and ack.changes["w1"] == schema.Change(old=old_w[0], new=3.0)
        assert wait_for(lambda: op.records("proc-1")[-1].t_s >= ack.t_s, 5.0)
        by_t = {round(r.t_s / DT_S): r for r in op.records("proc-1")}
        k = round(ack.t_s / DT_S)
        assert (by_t[k - 1].w1, by_t[k - 1].w2) == old_w  # the record before the ack: old weights
        assert (by_t[k].w1, by_t[k].w2) == (3.0, 0.3)  # the next record after the command: new weights
        assert by_t[k].counters.cmds_ok == 1
        cfg = bus.query_config(op.session, "proc-1")
        assert cfg is not None and (cfg.w1, cfg.w2) == (3.0, 0.3)
        assert_gapless(op.records("proc-1"))


def test_a_flood_of_garbage_leaves_the_control_rate_undisturbed(operator_for) -> None:
    ep = endpoint()
    with glider("sim", "--id", "flood", "--zenoh-listen", ep):
        op = operator_for(bus.ZenohOptions(connect=(ep,)))
        assert wait_for(lambda: len(op.records("flood")) >= 10)
        key = schema.cmd_key("flood")
        garbage = [b"{", b"\xff" * 300, b'{"type":"weights","id":"x","w1":NaN,"w2":1}', b"[]" * 100,
                   b'{"type":"warp","id":"y"}', b'{"type":"manual","id":"z","u_m":1}', b"x" * 5000]
        # 35,000 garbage commands, paced at 20,000/s: thousands of times any operator's rate and far past the
        # queue bound, paced so that the test exercises the vehicle's defences rather than the saturation of a
        # shared 2-core box. (The control rate during a flood is a figure: bench/process.py.)
        seq_before = op.records("flood")[-1].seq
        sent = 0
        t_start = time.monotonic()
        while sent < 35_000:
            for g in garbage:
                op.session.put(key, g)
            sent += len(garbage)
            ahead = t_start + sent / 20_000 - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
        seq_after = op.records("flood")[-1].seq

        def drained() -> bool:  # three records without a new refusal or drop: the queue is empty again
            last3 = op.records("flood")[-3:]
            return last3[0].seq > seq_after and \
                len({(r.counters.cmds_rejected, r.counters.cmds_dropped) for r in last3}) == 1

        assert wait_for(drained)
        op.session.put(key, json.dumps({"type": "reference", "id": "still-there", "yaw_rad": 0.2}))
        assert wait_for(lambda: op.ack("still-there") is not None, 5.0)
        assert op.ack("still-there").ok
        recs = op.records("flood")
        assert_gapless(recs)
        assert seq_after > seq_before  # the control steps went on during the flood
        last = recs[-1].counters
        assert last.cmds_rejected > 50 and last.cmds_dropped > 10_000
        # Counters right: every refusal was acked (on receipt), at most cmds_per_step (16) per control step.
        t_ack = op.ack("still-there").t_s
        assert wait_for(lambda: op.records("flood")[-1].t_s >= t_ack + 5 * DT_S, 5.0)
        settled = op.records("flood")[-1]
        with op._lock:
            refused = [e for e in op.events if isinstance(e, schema.AckEvent) and not e.ok]
        assert settled.counters.cmds_ok == 1 and len(refused) == settled.counters.cmds_rejected
        assert settled.counters.cmds_rejected <= 16 * (settled.seq + 1)
        assert all(e.error for e in refused)
        errors = [e for e in op.events if isinstance(e, schema.NoticeEvent) and e.type == "error"]
        assert 1 <= len(errors) <= time.monotonic() - t_start + 1  # reported, rate-limited (one per second)


def test_the_glider_command_runs_openblas_on_one_thread() -> None:
    """server.cli sets OPENBLAS_NUM_THREADS=1 before numpy loads: no OpenBLAS worker threads in the process."""
    probe = ("import os, {first}numpy; numpy.ones((64, 64)) @ numpy.ones((64, 64)); "
             "print(len(os.listdir('/proc/self/task')))")
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}

    def threads(first: str, **extra: str) -> int:
        out = subprocess.run([sys.executable, "-c", probe.format(first=first)], capture_output=True, text=True,
                             env={**env, **extra}, timeout=60, check=True)
        return int(out.stdout.split()[-1])

    assert threads("server.cli, ") == 1
    if (os.cpu_count() or 1) > 1:  # the probe has teeth: without the setting OpenBLAS starts its workers
        assert threads("") > 1
    assert threads("server.cli, ", OPENBLAS_NUM_THREADS="2") == 2  # an explicit setting wins


def test_two_processes_joined_through_glider_router(operator_for) -> None:
    """The sims and this operator are Zenoh *clients*: they can only reach each other through the router."""
    ep = endpoint()
    with glider("router", "--zenoh-listen", ep), \
            glider("sim", "--id", "ra", "--zenoh-mode", "client", "--zenoh-connect", ep), \
            glider("sim", "--id", "rb", "--count", "2", "--zenoh-mode", "client", "--zenoh-connect", ep):
        op = operator_for(bus.ZenohOptions(mode="client", connect=(ep,)))
        ids = {"ra", "rb-0", "rb-1"}
        assert wait_for(lambda: {r.glider for r in op.telemetry} == ids), {r.glider for r in op.telemetry}
        assert wait_for(lambda: op.alive() == ids, 10.0)
        op.session.put(schema.cmd_key("rb-1"), json.dumps({"type": "controller", "id": "via-router",
                                                           "enabled": False}))
        assert wait_for(lambda: op.ack("via-router") is not None, 5.0)
        ack = op.ack("via-router")
        assert ack.ok and ack.glider == "rb-1"
        assert wait_for(lambda: op.records("rb-1")[-1].mode == "off", 5.0)
        assert op.records("rb-0")[-1].mode == "auto" and op.records("ra")[-1].mode == "auto"
        for g in ids:
            assert_gapless(op.records(g))


def test_peer_processes_join_without_a_router(operator_for) -> None:
    """One sim listens, another connects to it, the operator connects to the first only: it sees both."""
    ep = endpoint()
    with glider("sim", "--id", "pa", "--zenoh-listen", ep), glider("sim", "--id", "pb", "--zenoh-connect", ep):
        op = operator_for(bus.ZenohOptions(connect=(ep,)))
        assert wait_for(lambda: {r.glider for r in op.telemetry} == {"pa", "pb"}), {r.glider for r in op.telemetry}
        assert wait_for(lambda: op.alive() == {"pa", "pb"}, 10.0)
        op.session.put(schema.cmd_key("pb"), json.dumps({"type": "weights", "id": "to-pb", "w1": 2, "w2": 0.2}))
        assert wait_for(lambda: op.ack("to-pb") is not None, 5.0) and op.ack("to-pb").ok


def test_the_vehicle_keeps_steering_on_its_last_settings_without_an_operator(operator_for) -> None:
    ep = endpoint()
    with glider("sim", "--id", "alone", "--zenoh-listen", ep):
        first = operator_for(bus.ZenohOptions(connect=(ep,)))
        assert wait_for(lambda: len(first.records("alone")) >= 3)
        first.session.put(schema.cmd_key("alone"), json.dumps({"type": "reference", "id": "set", "yaw_rad": 0.3}))
        assert wait_for(lambda: first.ack("set") is not None, 5.0)
        last_seq = first.records("alone")[-1].seq
        first.close()  # the operator goes away
        time.sleep(1.5)
        second = operator_for(bus.ZenohOptions(connect=(ep,)))
        assert wait_for(lambda: len(second.records("alone")) >= 20)
        recs = second.records("alone")
        summary = [(r.seq, round(r.yaw_rad, 4), r.ref_yaw_rad, r.mode) for r in recs[:: max(1, len(recs) // 5)]]
        assert recs[0].seq > last_seq + 10, summary  # it went on stepping while nobody listened
        assert all(r.ref_yaw_rad == pytest.approx(0.3) and r.mode == "auto" for r in recs), summary
        assert recs[-1].yaw_rad > max(recs[0].yaw_rad, 0.0), summary  # turning toward the reference it was given


def test_speed_runs_simulated_time_faster_than_the_wall(operator_for) -> None:
    ep = endpoint()
    with glider("sim", "--id", "quick", "--speed", "5", "--zenoh-listen", ep):
        op = operator_for(bus.ZenohOptions(connect=(ep,)))
        assert wait_for(lambda: len(op.records("quick")) >= 10)
        n0 = len(op.records("quick"))

        def outruns_the_wall() -> bool:  # simulated time more than twice the wall time (5x nominal; bench/)
            recs = op.records("quick")[n0:]
            return len(recs) > 20 and recs[-1].t_s - recs[0].t_s > 2.0 * (recs[-1].wall_time - recs[0].wall_time)

        assert wait_for(outruns_the_wall)
        assert_gapless(op.records("quick"))


def test_a_fast_fleet_process_runs_far_above_real_time(operator_for) -> None:
    ep = endpoint()
    with glider("sim", "--id", "fast", "--count", "2", "--fast", "--zenoh-listen", ep):
        op = operator_for(bus.ZenohOptions(connect=(ep,)))
        assert wait_for(lambda: len(op.records("fast-1")) > 100)
        first = op.records("fast-0")[0]
        # 600 s of simulated time within the 30 s wait: 20 times real time at the least (its figure: bench/)
        assert wait_for(lambda: op.records("fast-0")[-1].t_s - first.t_s > 600.0)
        assert {r.glider for r in op.telemetry} == {"fast-0", "fast-1"}


@pytest.mark.parametrize(("args", "message"), [
    (["--id", "Bad Id"], "invalid glider id"),
    (["--id", "ok", "--count", "0"], "--count must be >= 1"),
    (["--id", "ok", "--scenario", "storm"], "unknown scenario"),
    (["--id", "x" * 31, "--count", "12"], "invalid glider id"),
    (["--id", "ok", "--zenoh-config", "/nonexistent/z.json5"], "cannot read zenoh config"),
    (["--id", "ok", "--zenoh-listen", "PORT_IN_USE"], "glider sim: zenoh:"),
])
def test_sim_refuses_bad_arguments(args: list[str], message: str) -> None:
    with socket.socket() as taken:  # a port someone else listens on
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        args = [a.replace("PORT_IN_USE", f"tcp/127.0.0.1:{taken.getsockname()[1]}") for a in args]
        out = subprocess.run([sys.executable, "-m", "server", "sim", *args], capture_output=True, text=True,
                             timeout=60)
    assert out.returncode == 2 and message in out.stdout + out.stderr, out.stdout + out.stderr


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_ends_the_dive_withdraws_liveliness_and_exits_0(operator_for, sig: signal.Signals) -> None:
    """SIGTERM (a service manager) and SIGINT (Ctrl-C, sent to the whole process group as a terminal does)
    both stop ``glider sim`` in order: the open dive gets its ``end`` event, the liveliness token is withdrawn
    (a DELETE reaches a real subscriber), and the exit code is 0, not death by the signal."""
    ep = endpoint()
    with glider("sim", "--id", "sig", "--zenoh-listen", ep) as proc:
        op = operator_for(bus.ZenohOptions(connect=(ep,)))
        alive: list[str] = []

        def on_alive(s: zenoh.Sample) -> None:
            alive.append(f"{'PUT' if s.kind == zenoh.SampleKind.PUT else 'DELETE'} {s.key_expr}")

        op.session.liveliness().declare_subscriber(schema.ALL_ALIVE, on_alive, history=True)
        assert wait_for(lambda: alive == ["PUT glider/sig/alive"] and len(op.records("sig")) >= 3)
        dive = op.records("sig")[-1].dive
        assert dive is not None
        if sig == signal.SIGINT:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0, out
    assert wait_for(lambda: alive[-1:] == ["DELETE glider/sig/alive"], 10.0), alive

    def dive_events() -> list[tuple[str, str]]:
        with op._lock:
            return [(e.phase, e.dive) for e in op.events if isinstance(e, schema.DiveEvent)]

    assert wait_for(lambda: ("end", dive) in dive_events(), 10.0), dive_events()
    recs = op.records("sig")
    assert_gapless(recs)
    assert all(r.dive == dive for r in recs)
