"""``glider record``: the dive recorder alone (no HTTP service), e.g. beside a Zenoh router on a shore machine.

Also the recording set-up that ``glider serve`` and ``glider up`` share (:func:`add_record_arguments`,
:func:`recording`): the data folder (``--data DIR``, env ``GLIDER_DATA``, default ``./glider-data``), its
catalog and change history, the recorder, and Rerun live (``--rerun off|serve|spawn|connect URL``, env
``GLIDER_RERUN``; ``glider up`` defaults to ``serve``, ``serve`` and ``record`` to ``off``).
"""
from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

HELP = "record every dive on the bus into the data folder (no HTTP service)"


def add_record_arguments(parser: argparse.ArgumentParser, default_rerun: str, switch: bool = True) -> None:
    """``--data`` and ``--rerun`` (and the Rerun ports), shared by ``up``, ``serve`` and ``record``; with
    ``switch``, ``--no-record`` too (the service without a recorder: its history then lasts as long as it)."""
    g = parser.add_argument_group("recording", "where dives are recorded, and Rerun live")
    if switch:
        g.add_argument("--no-record", dest="record", action="store_false", default=None,
                       help="record nothing (no data folder; the change history lasts as long as the process; "
                            "env GLIDER_RECORD=false)")
    g.add_argument("--data", default=None, metavar="DIR",
                   help="data folder: catalog.sqlite and dives/ (default ./glider-data, env GLIDER_DATA)")
    g.add_argument("--rerun", nargs="+", default=None, metavar="MODE",
                   help=f"Rerun live: off, serve (gRPC server + web viewer on --host), spawn (native viewer) or "
                        f"connect URL (default {default_rerun}, env GLIDER_RERUN)")
    g.add_argument("--rerun-grpc-port", type=int, default=None, metavar="PORT",
                   help="Rerun gRPC port for serve and spawn (default 9876, env GLIDER_RERUN_GRPC_PORT)")
    g.add_argument("--rerun-web-port", type=int, default=None, metavar="PORT",
                   help="Rerun web viewer port for serve (default 9090, env GLIDER_RERUN_WEB_PORT)")
    parser.set_defaults(default_rerun=default_rerun)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from server.bus import add_zenoh_arguments

    parser.add_argument("--host", default=None,
                        help="bind address of the Rerun server (default 127.0.0.1, env GLIDER_HOST)")
    add_record_arguments(parser, default_rerun="off", switch=False)
    add_zenoh_arguments(parser)


def record_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The ``Settings`` fields the recording options of ``args`` set (unset ones keep the environment's)."""
    out: dict[str, Any] = {}
    if getattr(args, "record", None) is not None:
        out["record"] = args.record
    if getattr(args, "data", None) is not None:
        out["data"] = Path(args.data)
    if getattr(args, "rerun", None) is not None:
        out["rerun"] = " ".join(args.rerun)
    for name in ("rerun_grpc_port", "rerun_web_port"):
        if getattr(args, name, None) is not None:
            out[name] = getattr(args, name)
    return out


@dataclass
class Recording:
    """What :func:`recording` set up: the catalog, the history on it, Rerun live, the recorder, the archive, and
    the bus ingest the recorder reads (for the service to share: each payload parsed once)."""

    catalog: Any
    history: Any
    live: Any = None  # all None with --no-record
    recorder: Any = None
    archive: Any = None
    ingest: Any = None

    def routers(self) -> list[Any]:
        """The service's ``/api/dives*`` and ``/api/rerun`` routes over this data folder (none without one)."""
        from server.service.routes.dives import router_for

        return [router_for(self.archive, self.history, self.live.info)] if self.archive is not None else []

    def viewer_origin(self) -> str | None:
        """The web viewer's origin (to allow it to fetch a dive's .rrd from the service), if served."""
        if self.live is None or not self.live.viewer_url:
            return None
        return f"http://{self.live.options.host}:{self.live.options.web_port}"


@contextlib.contextmanager
def recording(session: Any, settings: Any, default_rerun: str) -> Iterator[Recording]:
    """Open the data folder, start Rerun live and the recorder on ``session``; stop them at the end.

    Raises ``SystemExit`` with the reason for a catalog that cannot be used, a folder another recorder holds,
    or a malformed ``--rerun``.
    """
    from server.ingest import BusIngest
    from server.records.archive import DiveArchive
    from server.records.catalog import CATALOG_FILE, Catalog, CatalogError
    from server.records.recorder import Recorder, RecorderBusy
    from server.records.rerun_live import RerunLive, RerunOptions, parse_rerun_arg
    from server.service.history import ChangeHistory

    if not getattr(settings, "record", True):
        yield Recording(catalog=None, history=ChangeHistory())
        return
    try:
        mode, url = parse_rerun_arg((settings.rerun or default_rerun).split())
        options = RerunOptions(mode=mode, url=url, host=settings.host, grpc_port=settings.rerun_grpc_port,
                               web_port=settings.rerun_web_port)
    except ValueError as exc:
        raise SystemExit(f"glider: {exc}") from None
    data = Path(settings.data)
    try:
        catalog = Catalog(data / CATALOG_FILE)
    except CatalogError as exc:
        raise SystemExit(f"glider: {exc}") from None
    live = RerunLive(options).start()
    # One ingest for the recorder and (serve, up) the service's fleet view: it lives as long as the recording,
    # so the recorder sees every dive from its first record to its end event, whenever the service starts.
    ingest = BusIngest(name="bus-ingest")
    recorder = Recorder(session, data, catalog, live, ingest=ingest)
    try:
        recorder.start()
    except RecorderBusy as exc:
        live.close()
        catalog.close()
        raise SystemExit(f"glider: {exc}") from None
    ingest.known = recorder.knows
    ingest.subscribe(session).start()
    history = ChangeHistory(catalog)
    history.add_listener(lambda record: recorder.note_change(record.model_dump(mode="json")))
    if live.viewer_url:
        print(f"rerun web viewer: {live.viewer_url}", flush=True)
    try:
        yield Recording(catalog, history, live, recorder, DiveArchive(data, catalog), ingest)
    finally:
        ingest.stop()  # what it holds reaches the recorder first
        recorder.stop()
        live.close()
        catalog.close()


def run(args: argparse.Namespace) -> int:
    from server.bus import zenoh_options_from_args
    from server.cli import open_bus, stop_on_signals, tune_garbage_collector
    from server.service.settings import Settings

    overrides = record_overrides(args) | ({"host": args.host} if args.host else {})
    settings = Settings(**overrides)
    stop = stop_on_signals()
    session = open_bus("record", zenoh_options_from_args(args))
    if session is None:
        return 2
    with session, recording(session, settings, args.default_rerun):
        print(f"glider record: recording every dive into {Path(settings.data).resolve()}", flush=True)
        tune_garbage_collector()
        stop.wait()
    return 0
