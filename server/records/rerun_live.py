"""Rerun live: where each dive's Rerun stream goes besides its ``recording.rrd`` (``--rerun MODE``).

Every dive has its own ``rr.RecordingStream`` (application ``glider_steering``, recording id = the dive id)
with the default batcher at a 1 s tick (the low-latency one wrote ten times the bytes, ECOSYSTEM.md B7), the
default blueprint of its glider, and ``set_sinks(FileSink(recording.rrd)[, GrpcSink(live)])``: the file and the
live viewer get the same stream. The modes:

``off``
    the ``.rrd`` files only.
``serve`` (``glider up``'s default)
    a gRPC server and Rerun's web viewer, both from the installed ``rerun-sdk``: its own ``rerun`` binary
    (``rerun_cli/rerun --serve-web --bind HOST --port G --web-viewer-port W --server-memory-limit M``),
    supervised by us, bound to ``HOST`` (loopback by default) and dying with this process (``PR_SET_PDEATHSIG``).
    Not ``rr.serve_grpc`` / ``rr.serve_web_viewer``: in 0.41 both bind every interface (observed with ``ss``;
    ``serve_web_viewer`` has no host parameter), and a server owned by a Python stream dies with that stream
    (rerun-io/rerun#12313), whereas dives come and go. The server keeps at most ``M`` (256 MiB by default) of
    the streams for late viewers, dropping the oldest first.
``spawn``
    a native Rerun viewer started with ``rr.spawn`` on the gRPC port (needs a display; not exercised by the
    tests here, which have none).
``connect URL``
    an existing viewer or server, e.g. ``rerun+http://127.0.0.1:9876/proxy``.

If the server cannot start (a port taken, the binary missing), the recorder goes on with the files alone and
says so in the log and in :meth:`RerunLive.info` (which the panel reads for its viewer link).
"""
from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal
from urllib.parse import quote

import rerun as rr

from server.bus import name_os_thread
from server.records.rerun_sink import RerunSink, blueprint, value_row

log = logging.getLogger(__name__)

APP_ID = "glider_steering"
RerunMode = Literal["off", "serve", "spawn", "connect"]
MODES: tuple[RerunMode, ...] = ("off", "serve", "spawn", "connect")
DIVE_FLUSH_TICK_S = 5.0  # a dive stream's batcher tick (_dive_batcher)
# One dive's send per slot at most (RerunWorker): 5 sends a second however large the fleet, each 1.2-2 ms of CPU
# whatever its rows, Rerun's own threads included (docs/performance.md, issue 12's sixth session: the Rerun worker
# thread 0.030-0.036 cores at 100 gliders with 0.05 s slots, 0.024-0.027 with 0.1 s, 0.017-0.024 with 0.2 s).
SEND_SLOT_S = 0.2


@dataclass(frozen=True)
class RerunOptions:
    """How the recorder shows its streams live.

    Parameters
    ----------
    mode
        ``off``, ``serve``, ``spawn`` or ``connect`` (module docstring).
    url
        The gRPC URL to connect to (``connect`` only).
    host
        Bind address of the served gRPC server and web viewer (``serve``); loopback by default.
    grpc_port, web_port
        Ports of the gRPC server and of the web viewer (``serve``; ``spawn`` uses ``grpc_port``).
    memory_limit
        The served gRPC server's buffer for late viewers (oldest data dropped first); never ``0B`` (that also
        drops the recording headers: a late viewer then sees nothing).
    cors_origins
        Browser origins besides localhost allowed to read the gRPC stream (a panel opened on another host).
    """

    mode: RerunMode = "off"
    url: str | None = None
    host: str = "127.0.0.1"
    grpc_port: int = 9876
    web_port: int = 9090
    memory_limit: str = "256MiB"
    cors_origins: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"rerun mode must be one of {MODES}, got {self.mode!r}")
        if (self.mode == "connect") != (self.url is not None):
            raise ValueError("a URL goes with 'connect' and only with it: --rerun connect rerun+http://HOST:P/proxy")
        if self.url is not None and not self.url.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            raise ValueError(f"rerun URL must start with rerun+http://, rerun:// or rerun+https://: {self.url!r}")
        if self.memory_limit.strip().upper() in ("0", "0B"):
            raise ValueError("a rerun server memory limit of 0 drops the recording headers too: give e.g. 64MiB")


def parse_rerun_arg(values: Sequence[str]) -> tuple[RerunMode, str | None]:
    """``["serve"]`` -> ``("serve", None)``, ``["connect", URL]`` -> ``("connect", URL)``; ``ValueError`` else."""
    if not values or values[0] not in MODES:
        raise ValueError(f"--rerun takes one of {', '.join(MODES)} (connect with a URL), got {list(values)}")
    mode: RerunMode = values[0]  # type: ignore[assignment]
    if mode == "connect":
        if len(values) != 2:
            raise ValueError("--rerun connect needs one URL, e.g. rerun+http://127.0.0.1:9876/proxy")
        return mode, values[1]
    if len(values) != 1:
        raise ValueError(f"--rerun {mode} takes no URL")
    return mode, None


def rerun_binary() -> Path:
    """The ``rerun`` executable shipped in the rerun-sdk wheel (``rerun_cli/rerun``), not its Python wrapper."""
    import rerun_cli

    return Path(rerun_cli.__file__).with_name("rerun")


try:  # loaded here, not between fork and exec, where another thread may hold the loader's lock
    _LIBC: ctypes.CDLL | None = ctypes.CDLL(None, use_errno=True)
except OSError:
    _LIBC = None


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Ask Linux to SIGTERM the child when its parent dies (even by kill -9), so no server outlives us."""
    with contextlib.suppress(OSError, AttributeError):
        if _LIBC is not None:
            _LIBC.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _port_open(host: str, port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex((host, port)) == 0


class RerunLive:
    """The live side of every dive stream (see the module docstring); :meth:`start` it once, :meth:`close` last."""

    def __init__(self, options: RerunOptions | None = None) -> None:
        self.options = options if options is not None else RerunOptions()
        self._child: subprocess.Popen[bytes] | None = None
        self.grpc_url: str | None = None
        self.viewer_url: str | None = None
        self.error: str | None = None

    def start(self, timeout_s: float = 20.0) -> RerunLive:
        o = self.options
        try:
            if o.mode == "serve":
                self._serve(timeout_s)
            elif o.mode == "spawn":
                rr.spawn(port=o.grpc_port, connect=False, memory_limit="25%", server_memory_limit=o.memory_limit,
                         hide_welcome_screen=True)
                self.grpc_url = f"rerun+http://127.0.0.1:{o.grpc_port}/proxy"
            elif o.mode == "connect":
                self.grpc_url = o.url
        except (OSError, RuntimeError) as exc:
            self.error = f"rerun {o.mode} failed: {exc}; recording the .rrd files only"
            log.error("%s", self.error)
            self.close()
        if self.grpc_url:
            log.info("rerun live (%s): %s%s", o.mode, self.grpc_url,
                     f", web viewer {self.viewer_url}" if self.viewer_url else "")
        return self

    def _serve(self, timeout_s: float) -> None:
        o = self.options
        for port in (o.grpc_port, o.web_port):
            if _port_open(o.host, port):
                raise OSError(f"port {o.host}:{port} is already taken")
        cmd = [str(rerun_binary()), "--serve-web", "--bind", o.host, "--port", str(o.grpc_port),
               "--web-viewer-port", str(o.web_port), "--server-memory-limit", o.memory_limit]
        for origin in o.cors_origins:
            cmd += ["--cors-allow-origin", origin]
        # Its own session: a Ctrl-C in the terminal reaches us, and we stop it after the last dive is flushed
        # (killed with the terminal's process group first, it would cost the dives' last second of Rerun data).
        self._child = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                       stderr=subprocess.DEVNULL, preexec_fn=_die_with_parent,
                                       start_new_session=True)
        deadline = time.monotonic() + timeout_s
        while not (_port_open(o.host, o.grpc_port) and _port_open(o.host, o.web_port)):
            if self._child.poll() is not None:
                raise OSError(f"the rerun server exited with {self._child.returncode}")
            if time.monotonic() > deadline:
                raise OSError(f"the rerun server did not listen within {timeout_s:g} s")
            time.sleep(0.05)
        host = f"[{o.host}]" if ":" in o.host else o.host
        self.grpc_url = f"rerun+http://{host}:{o.grpc_port}/proxy"
        self.viewer_url = f"http://{host}:{o.web_port}/?url={quote(self.grpc_url, safe='')}"

    @property
    def running(self) -> bool:
        if self.options.mode == "serve":
            return self._child is not None and self._child.poll() is None
        return self.grpc_url is not None

    def info(self) -> dict[str, Any]:
        """What the panel and ``/api/rerun`` show: mode, URLs, whether it runs, and why not."""
        return {"mode": self.options.mode, "grpc_url": self.grpc_url, "viewer_url": self.viewer_url,
                "running": self.running, "error": self.error}

    def dive_stream(self, dive: str, glider: str, rrd_path: Path) -> tuple[rr.RecordingStream, RerunSink]:
        """A new stream for ``dive`` writing ``rrd_path`` (truncated) and, when live, to the viewer."""
        rec = rr.RecordingStream(APP_ID, recording_id=dive, batcher_config=_dive_batcher())
        sinks: list[Any] = [rr.FileSink(str(rrd_path))]
        if self.grpc_url is not None and self.running:
            sinks.append(rr.GrpcSink(self.grpc_url))
        rec.set_sinks(*sinks, default_blueprint=blueprint([glider]))
        return rec, RerunSink(rec)

    def close(self) -> None:
        child, self._child = self._child, None
        if child is not None and child.poll() is None:
            child.terminate()
            try:
                child.wait(5)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait(5)


def _dive_batcher() -> rr.ChunkBatcherConfig:
    """The default batcher with a 5 s tick instead of 200 ms: the rows already come in batches (every >= 1 s,
    :class:`RerunWorker`), so the tick only groups the events (a live event shows within 5 s; a dive's close
    flushes its stream), and 100 open dives' batcher threads woke 500 times a second (measured: 100 idle streams
    0.027 cores with the default tick, 0.018 with a 5 s one; with a file sink alone 0.0031-0.0040 at a 1 s tick,
    0.0006-0.0009 at 5 s)."""
    return rr.ChunkBatcherConfig(flush_tick=DIVE_FLUSH_TICK_S)


def end_stream(rec: rr.RecordingStream, timeout_s: float = 5.0) -> None:
    """Flush a dive stream (its ``.rrd`` gets its footer) and let it go."""
    try:
        rec.flush(timeout_sec=timeout_s)
    finally:
        rec.disconnect()


def free_ended_streams() -> None:
    """Let Rerun drop the streams nothing refers to any more (a closed dive's): dropping the last Python
    reference to a ``RecordingStream`` only disconnects it, and its threads (a batcher, a file writer, a gRPC
    client) lived as long as the process, four for every dive ever recorded (measured with rerun-sdk 0.41;
    ``rr.init`` does the same sweep). The blueprint stream Rerun makes for each dive's default blueprint stays:
    nothing here can free it (its batcher ticks slowly, see ``server/cli/__init__.py``)."""
    import rerun_bindings

    cleanup = getattr(rerun_bindings, "flush_and_cleanup_orphaned_recordings", None)
    if cleanup is not None:
        cleanup()


def rebuild_rrd(folder: Path, glider: str, records: Sequence[Any], events: Sequence[Any],
                rrd_name: str = "recording.rrd") -> Path:
    """Write ``folder/rrd_name`` anew from a dive's records and events (after a crash), replacing it atomically."""
    tmp = folder / (rrd_name + ".tmp")
    rec = rr.RecordingStream(APP_ID, recording_id=folder.name)
    rec.set_sinks(rr.FileSink(str(tmp)), default_blueprint=blueprint([glider]))
    sink = RerunSink(rec)
    if records:
        sink.log_telemetry_batch(records)
    for ev in events:
        sink.log_event(ev)
    end_stream(rec)
    os.replace(tmp, folder / rrd_name)
    return folder / rrd_name


class RerunWorker:
    """The thread that feeds every dive's Rerun stream, so that Rerun never delays a CSV row.

    The recorder hands it operations (:meth:`open`, :meth:`rows`, :meth:`event`, :meth:`text`, :meth:`close`);
    rows wait per dive and go out column-wise every ``period_s``. Past ``capacity`` waiting operations new ones
    are dropped and counted (``dropped``): Rerun is a view of the dive, the CSV its record.

    Parameters
    ----------
    live
        Where the streams go besides their ``.rrd`` (:class:`RerunLive`, started).
    period_s
        How often waiting rows are sent, s, with few dives open; with many, every :data:`SEND_SLOT_S` x open
        dives (2 s for 10, 20 s for 100): Rerun's cost is per call (one record batch per dive: measured 1.15 ms
        of CPU fixed plus 2.7 µs a row, the ``.rrd`` writer's share included), so the calls per second stay
        bounded (5) as the fleet grows, and a big fleet's live view lags more (the panel's own live view, over
        the WebSocket, does not).
    """

    def __init__(self, live: RerunLive, period_s: float = 1.0, capacity: int = 100_000) -> None:
        import queue

        self.live = live
        self.period_s = period_s
        self._ops: queue.Queue[tuple[Any, ...]] = queue.Queue(capacity)
        self._streams: dict[str, tuple[rr.RecordingStream, RerunSink, str]] = {}
        self._rows: dict[str, list[Any]] = {}
        self._incoming: dict[str, list[Any]] = {}  # rows handed over since the last send, under _lock
        self._lock = threading.Lock()
        self.dropped = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="rerun-worker", daemon=True)
        self._thread.start()

    def _put(self, *op: Any) -> None:
        import queue

        try:
            self._ops.put_nowait(op)
        except queue.Full:
            self.dropped += 1

    def open(self, dive: str, glider: str, rrd_path: Path, replay_csv: Path | None = None) -> None:
        """Start the stream of ``dive`` (a resumed one first gets the rows of ``replay_csv`` back)."""
        self._put("open", dive, glider, rrd_path, replay_csv)

    def rows(self, records: Mapping[str, Sequence[Any]]) -> None:
        """Hand rows over, ``{dive: records}`` (the recorder's cycle: one lock for all; the thread is not woken,
        it takes them at its next send). What waits is each record's
        :func:`~server.records.rerun_sink.value_row`, not the record: a tuple instead of a record's objects for the
        garbage collector to walk, for the seconds until the send."""
        values = {dive: list(map(value_row, recs)) for dive, recs in records.items()}
        with self._lock:
            for dive, rows in values.items():
                self._incoming.setdefault(dive, []).extend(rows)

    def event(self, dive: str, event: Any) -> None:
        self._put("event", dive, event)

    def text(self, dive: str, t_s: float, wall_time: float, text: str) -> None:
        self._put("text", dive, t_s, wall_time, text)

    def close(self, dive: str) -> None:
        """Send what waits, give the ``.rrd`` its footer and end the stream."""
        self._put("close", dive)

    def stop(self, timeout_s: float = 30.0) -> None:
        """Close every stream and end the thread."""
        self._ops.put(("stop",))
        self._thread.join(timeout_s)

    def _run(self) -> None:
        import queue

        name_os_thread("rerun-worker")
        next_send = time.monotonic() + self.period_s
        while True:
            try:
                op = self._ops.get(timeout=max(0.0, next_send - time.monotonic()))
            except queue.Empty:
                op = None
            if op is not None and op[0] == "stop":
                for dive in list(self._streams):
                    self._do("close", dive)
                return
            if op is not None:
                self._do(*op)
                if op[0] == "open":
                    # Opening a stream holds the GIL for ~15 ms; a fleet opens 100 dives at once. A pause after
                    # each lets the recorder's writer thread flush its rows meanwhile (measured: without it the
                    # first seconds' rows of 100 new dives waited up to 2 s for their flush).
                    time.sleep(0.02)
            if time.monotonic() >= next_send:
                self._take_incoming()
                for dive in list(self._rows):
                    if dive in self._streams:  # rows of a dive whose "open" is still queued wait for it
                        self._send(dive)
                next_send = time.monotonic() + max(self.period_s, SEND_SLOT_S * len(self._streams))

    def _do(self, kind: str, dive: str, *args: Any) -> None:
        try:
            if kind == "open":
                glider, rrd_path, replay_csv = args
                if dive in self._streams:
                    self._do("close", dive)
                rec, sink = self.live.dive_stream(dive, glider, rrd_path)
                self._streams[dive] = (rec, sink, glider)
                if replay_csv is not None:
                    from server.records.telemetry_csv import read_telemetry_csv

                    records = list(read_telemetry_csv(replay_csv))
                    if records:
                        sink.log_telemetry_batch(records)
            elif kind == "event" and dive in self._streams:
                self._streams[dive][1].log_event(args[0])
            elif kind == "text" and dive in self._streams:
                rec, sink, glider = self._streams[dive]
                sink.log_text(glider, *args)
            elif kind == "close" and dive in self._streams:
                self._take_incoming()
                self._send(dive)
                rec, sink, _ = self._streams.pop(dive)
                end_stream(rec)
                del rec, sink
                free_ended_streams()
        except Exception as exc:  # a view's failure must never stop the recorder
            self.errors += 1
            log.warning("rerun: %s of dive %s failed: %r", kind, dive, exc)

    def _take_incoming(self) -> None:
        with self._lock:
            incoming, self._incoming = self._incoming, {}
        for dive, rows in incoming.items():
            self._rows.setdefault(dive, []).extend(rows)

    def _send(self, dive: str) -> None:
        rows = self._rows.pop(dive, None)
        if rows and dive in self._streams:
            try:
                _, sink, glider = self._streams[dive]
                sink.log_value_rows(glider, rows)
            except Exception as exc:
                self.errors += 1
                log.warning("rerun: sending %d rows of dive %s failed: %r", len(rows), dive, exc)
