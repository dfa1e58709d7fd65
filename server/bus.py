"""The Zenoh bus: session options shared by every ``glider`` command, and small helpers over the session.

Every process of the system opens its session through :func:`open_session` with a :class:`ZenohOptions`, built
from the command line by :func:`add_zenoh_arguments` / :func:`zenoh_options_from_args`. Options apply on top of an
optional Zenoh configuration file (``--zenoh-config``); the command line wins over the file.

A secured bus (``docs/operations.md``) adds user/password authentication: ``--zenoh-user NAME`` with
``--zenoh-password-file FILE`` (the password is read from a file, never from the command line, and never logged),
and TLS or mTLS and the router's access control through a configuration file (templates in ``deploy/zenoh/``).

Multicast scouting is **off** unless asked for, with ``--zenoh-scout`` or with
``scouting: {multicast: {enabled: true}}`` in the configuration file (Zenoh's own default is on; ours is off).
Sessions find each other through explicit ``--zenoh-connect`` / ``--zenoh-listen`` endpoints, a router, or gossip
among peers already connected. This keeps tests and CI hermetic and stops a laptop from joining a fleet by
accident.

Listening is **loopback only** unless asked for: without ``--zenoh-listen`` (and without ``listen/endpoints`` in
the configuration file) a peer listens on ``tcp/127.0.0.1:0`` and a router on ``tcp/127.0.0.1:7447``, where
Zenoh's own default is every interface. An open bus has no authentication: whoever reaches a listening endpoint
can put commands on ``glider/<id>/cmd``, forge acks and telemetry, and answer config queries, bypassing the
service's token and change history. Listening beyond loopback is an explicit option and is logged as a warning;
across machines, use Zenoh's TLS, user/password and access control (a configuration file).

Payloads are UTF-8 JSON (``application/json``) of the models in :mod:`server.schema`; no other module spells a
key. Zenoh callbacks run on Zenoh's threads: they must only enqueue (:class:`Inbox`), never block or step a
vehicle.
"""
from __future__ import annotations

import argparse
import collections
import json
import logging
import os
import stat
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Generic, Literal, TypeVar

import zenoh
from pydantic import BaseModel, ValidationError

from server import schema

log = logging.getLogger(__name__)

Mode = Literal["peer", "client", "router"]
MODES: tuple[Mode, ...] = ("peer", "client", "router")
JSON = zenoh.Encoding.APPLICATION_JSON
# Every reply of a query, not Zenoh's default "latest per key": two answers to one config query must be seen
# (one of them is a rogue responder), not silently merged into one.
CONSOLIDATION_NONE = zenoh.ConsolidationMode.NONE

T = TypeVar("T")

# Where a session listens when nobody said (Zenoh's default is every interface: tcp/[::]:0, tcp/[::]:7447).
LOOPBACK_LISTEN: dict[str, list[str]] = {"peer": ["tcp/127.0.0.1:0"], "router": ["tcp/127.0.0.1:7447"]}
_LOOPBACK_HOSTS = ("127.", "[::1]", "localhost")


# --- session options ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ZenohOptions:
    """How a process joins the Zenoh network.

    Parameters
    ----------
    mode
        ``"peer"`` (default), ``"client"`` (only through a router) or ``"router"`` (``glider router``).
    connect
        Endpoints to connect to, e.g. ``("tcp/10.0.0.2:7447",)``.
    listen
        Endpoints to listen on, e.g. ``("tcp/127.0.0.1:7447",)``; empty means the configuration file's, else
        loopback only (``LOOPBACK_LISTEN``, see the module docstring).
    config_file
        A Zenoh JSON5 configuration file; the fields above override its values.
    scout
        Enable multicast scouting (off by default, see the module docstring).
    user, password_file
        Zenoh user/password authentication (``transport/auth/usrpwd``): the user name, and a file holding the
        password (its first line). Both or neither.
    """

    mode: Mode = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    scout: bool = False
    user: str | None = None
    password_file: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"zenoh mode must be one of {MODES}, got {self.mode!r}")
        for ep in (*self.connect, *self.listen):
            if not isinstance(ep, str) or "/" not in ep:
                raise ValueError(f"zenoh endpoint must look like 'tcp/HOST:PORT', got {ep!r}")
        if (self.user is None) != (self.password_file is None):
            raise ValueError("--zenoh-user and --zenoh-password-file go together")
        if self.user is not None and not self.user.strip():
            raise ValueError("--zenoh-user must not be empty")


def add_zenoh_arguments(parser: argparse.ArgumentParser, *, with_mode: bool = True) -> None:
    """Add ``--zenoh-connect``, ``--zenoh-listen``, ``--zenoh-config``, ``--zenoh-scout`` (and ``--zenoh-mode``).

    ``--zenoh-connect`` and ``--zenoh-listen`` may be repeated or take comma-separated endpoints.
    """
    g = parser.add_argument_group("zenoh", "how this process joins the Zenoh network")
    g.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable, or comma-separated)")
    g.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable, or comma-separated); default loopback only "
                   "(tcp/127.0.0.1:0, a router tcp/127.0.0.1:7447). Beyond loopback, e.g. tcp/0.0.0.0:7448, "
                   "anyone who reaches it can command the vehicles")
    g.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="Zenoh JSON5 configuration file; the other --zenoh-* options override it")
    g.add_argument("--zenoh-scout", action="store_true",
                   help="enable multicast scouting (off by default: use explicit endpoints or a router)")
    g.add_argument("--zenoh-user", default=None, metavar="NAME",
                   help="user name for Zenoh user/password authentication (with --zenoh-password-file)")
    g.add_argument("--zenoh-password-file", default=None, metavar="FILE",
                   help="file whose first line is the Zenoh password (mode 600; never on the command line)")
    if with_mode:
        g.add_argument("--zenoh-mode", choices=("peer", "client"), default=None,
                       help="peer (default, or the config file's mode) or client (everything through a router)")


def _endpoints(values: Sequence[str] | None) -> tuple[str, ...]:
    out: list[str] = []
    for v in values or ():
        out.extend(e.strip() for e in v.split(",") if e.strip())
    return tuple(out)


def zenoh_options_from_args(args: argparse.Namespace, *, mode: Mode | None = None) -> ZenohOptions:
    """The :class:`ZenohOptions` of parsed arguments; ``mode`` forces a mode (``glider router``).

    Without ``--zenoh-mode`` the mode is the config file's, else ``"peer"``; multicast scouting is on only with
    ``--zenoh-scout`` or when the file enables it explicitly.
    """
    config_file = getattr(args, "zenoh_config", None)
    file_mode, file_scout = _file_settings(config_file) if config_file else (None, False)
    password_file = getattr(args, "zenoh_password_file", None)
    if password_file is not None:
        read_password(password_file)  # refuse a missing or weak password now, with the other option errors
    return ZenohOptions(
        mode=mode or getattr(args, "zenoh_mode", None) or file_mode or "peer",
        connect=_endpoints(getattr(args, "zenoh_connect", ())),
        listen=_endpoints(getattr(args, "zenoh_listen", ())),
        config_file=config_file,
        scout=bool(getattr(args, "zenoh_scout", False)) or file_scout,
        user=getattr(args, "zenoh_user", None),
        password_file=password_file,
    )


def _file_settings(path: str) -> tuple[Mode | None, bool]:
    """The mode and the multicast switch a Zenoh config file sets explicitly (``get_json`` is null if unset)."""
    try:
        conf = zenoh.Config.from_file(path)
    except zenoh.ZError as exc:
        raise ValueError(f"cannot read zenoh config {path}: {exc}") from None
    mode = json.loads(conf.get_json("mode"))
    if mode is not None and mode not in MODES:
        raise ValueError(f"{path}: zenoh mode must be one of {MODES}, got {mode!r}")
    return mode, json.loads(conf.get_json("scouting/multicast/enabled")) is True


def zenoh_config(opts: ZenohOptions) -> zenoh.Config:
    """Build the :class:`zenoh.Config` of ``opts`` (file first, then the explicit options on top)."""
    conf = zenoh.Config.from_file(opts.config_file) if opts.config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(opts.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(opts.scout))
    if opts.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(opts.connect)))
    if opts.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(opts.listen)))
    elif conf.get_json("listen/endpoints") == zenoh.Config().get_json("listen/endpoints"):  # the file set none
        conf.insert_json5("listen/endpoints", json.dumps(LOOPBACK_LISTEN))
    if opts.mode == "client" and json.loads(conf.get_json("connect/timeout_ms")) is None:
        # A client cannot work without its router; by default Zenoh gives up at once. Wait for it instead, so
        # that a vehicle started before the router does not crash (a config file's timeout_ms wins).
        conf.insert_json5("connect/timeout_ms", '{"client": -1}')
    if opts.user is not None and opts.password_file is not None:
        password = read_password(opts.password_file)
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(opts.user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return conf


MIN_PASSWORD_CHARS = 16


def read_password(path: str) -> str:
    """The first line of ``path``, stripped; refuses a missing, empty or short password (no weak secret)."""
    try:
        with open(path, encoding="utf-8") as f:
            password = f.readline().strip()
        mode = os.stat(path).st_mode
    except OSError as exc:
        raise ValueError(f"cannot read the zenoh password file {path}: {exc.strerror}") from None
    if len(password) < MIN_PASSWORD_CHARS:
        raise ValueError(f"the zenoh password in {path} is shorter than {MIN_PASSWORD_CHARS} characters")
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning("zenoh password file %s is readable by others (chmod 600 it)", path)
    return password


def open_listen_endpoints(conf: zenoh.Config, mode: Mode) -> list[str]:
    """The listen endpoints of ``conf`` (for ``mode``) beyond loopback that nothing secures: none if the
    configuration has user/password authentication or access control, and never a ``tls/``/``quic/`` one."""
    secured = json.loads(conf.get_json("transport/auth/usrpwd/user")) or json.loads(
        conf.get_json("access_control/enabled"))
    if secured:
        return []
    value = json.loads(conf.get_json("listen/endpoints"))
    endpoints = value.get(mode, []) if isinstance(value, dict) else value or []
    return [ep for ep in endpoints if not ep.split("/", 1)[-1].startswith(_LOOPBACK_HOSTS)
            and not ep.startswith(("tls/", "quic/"))]


def open_session(opts: ZenohOptions) -> zenoh.Session:
    """Open a Zenoh session; close it with ``session.close()`` (or use it as a context manager)."""
    if opts.mode == "client":
        log.info("zenoh client: waiting for a router at %s", ", ".join(opts.connect) or "(config file)")
    conf = zenoh_config(opts)
    for endpoint in open_listen_endpoints(conf, opts.mode):
        log.warning("zenoh listens on %s beyond loopback: anyone who reaches it can put commands, acks and "
                    "telemetry on this bus unless it is secured (docs/operations.md; docs/operator.md, 'What an "
                    "open bus allows')", endpoint)
    session = zenoh.open(conf)
    log.info("zenoh %s session %s (connect=%s, listen=%s, multicast scouting %s%s)", opts.mode, session.zid(),
             list(opts.connect), list(opts.listen), "on" if opts.scout else "off",
             f", user {opts.user}" if opts.user else "")
    return session


# --- JSON over the bus ----------------------------------------------------------------------------------------
def declare_json_publisher(session: zenoh.Session, key: str, *, express: bool = False) -> zenoh.Publisher:
    """A publisher of JSON payloads on ``key``.

    ``express=False`` (the default) lets Zenoh batch messages put in a burst (a fleet's tick puts one record per
    glider): an idle link still sends at once, so latency does not suffer. Express messages take one batch each,
    and a burst of them overflows the transmit queue, where the default congestion control (drop, so that a slow
    network never stalls the control loop) silently loses records.
    """
    return session.declare_publisher(key, encoding=JSON, express=express)


def put_json(session: zenoh.Session, key: str, msg: BaseModel) -> None:
    """Put one message of :mod:`server.schema` on ``key`` (e.g. a Command on ``schema.cmd_key(id)``)."""
    session.put(key, msg.model_dump_json(), encoding=JSON)


def payload_bytes(sample: zenoh.Sample) -> bytes:
    return bytes(sample.payload.to_bytes())


def query_config(session: zenoh.Session, glider: str, *, timeout_s: float = 2.0) -> schema.VehicleConfig | None:
    """Ask a vehicle's ``glider/<id>/config`` queryable; ``None`` if nobody valid answers within ``timeout_s``."""
    for reply in session.get(schema.config_key(glider), timeout=timeout_s, consolidation=CONSOLIDATION_NONE):
        if reply.ok is None:
            continue
        try:
            return schema.VehicleConfig.model_validate_json(payload_bytes(reply.ok))
        except ValidationError as exc:
            log.warning("invalid config reply for %s: %s", glider, exc)
    return None


# --- what callbacks may do: enqueue ---------------------------------------------------------------------------
class Inbox(Generic[T]):
    """A bounded, thread-safe FIFO between Zenoh callbacks (producers) and one consumer thread.

    Past ``capacity`` items, :meth:`offer` drops the new item and counts it: a flood can never grow memory or
    delay the consumer by more than ``capacity`` items.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._items: collections.deque[T] = collections.deque()
        self._lock = threading.Lock()
        self._dropped = 0

    def offer(self, item: T) -> bool:
        """Enqueue ``item``; ``False`` (and counted as dropped) if the inbox is full."""
        return self.offer_from(lambda: item)

    def offer_from(self, make: Callable[[], T]) -> bool:
        """Like :meth:`offer`, but build the item only if there is room (a flood then costs a counter bump)."""
        with self._lock:
            if len(self._items) >= self.capacity:
                self._dropped += 1
                return False
            self._items.append(make())
            return True

    def drain(self, max_items: int | None = None) -> list[T]:
        """Take up to ``max_items`` (all if ``None``) items, oldest first."""
        with self._lock:
            n = len(self._items) if max_items is None else min(max_items, len(self._items))
            return [self._items.popleft() for _ in range(n)]

    @property
    def dropped(self) -> int:
        return self._dropped

    def __len__(self) -> int:
        return len(self._items)


class RateLimitedLog:
    """Log a repeating condition at most once per ``interval_s`` per topic, saying how many were suppressed."""

    def __init__(self, logger: logging.Logger, interval_s: float = 5.0) -> None:
        self._logger = logger
        self._interval_s = interval_s
        self._last: dict[str, float] = {}
        self._suppressed: collections.Counter[str] = collections.Counter()

    def warning(self, topic: str, msg: str, *args: object) -> None:
        now = time.monotonic()
        last = self._last.get(topic)
        if last is not None and now - last < self._interval_s:
            self._suppressed[topic] += 1
            return
        n = self._suppressed.pop(topic, 0)
        self._last[topic] = now
        suffix = f" ({n} similar suppressed in the last {self._interval_s:g} s)" if n else ""
        self._logger.warning(msg + suffix, *args)


def undeclare_all(declared: Sequence[object]) -> None:
    """Undeclare Zenoh subscribers, publishers or tokens, ignoring those of a session already closed."""
    for entity in declared:
        try:
            entity.undeclare()  # type: ignore[attr-defined]
        except zenoh.ZError:  # the session may already be closed
            pass


def name_os_thread(name: str) -> None:
    """Give the calling thread ``name`` in the OS too (``top -H``, ``/proc/<pid>/task/<tid>/comm``; 15 bytes at
    most), so that a process's CPU can be told apart by thread (Python 3.11 names its threads for itself only).
    Best effort: nothing happens where ``prctl`` is missing."""
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(15, ctypes.c_char_p(name.encode()[:15]), 0, 0, 0)  # PR_SET_NAME
    except (OSError, AttributeError):
        pass
