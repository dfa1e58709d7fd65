"""Bridge benchmark: the vehicle runtime at 10 Hz steering the simulated board through a pty pair.

Per case, ``glider board``'s simulator (``server.vehicle.board.Board``, real time) and ``glider bridge``'s vehicle
(``server.vehicle.runtime.start_vehicle`` on a ``SerialPlant``, the recommended autopilot, a Zenoh session on
loopback) are joined by the null-modem pair of real ptys of ``tests/nullmodem.py``. A pty ignores the baud rate,
so the pair delivers each line when its last byte would have arrived on an 8N1 line at the case's rate (the
line's capacity and transmission delay). Cases: ``pty`` (no line-rate emulation: the baseline of the ratios),
115200 and 38400 baud (and with ``--all`` 19200 and 9600, to find the least rate that works).

Reported per case: deadline misses of the 10 Hz loop; the age of the measurement each step used, by the board's
clock (p50, p99, max; a step on hold counts with its stale age); the command round trip (host send -> board ack
arrival, p50/p99); steps on hold; the board -> host load (bit/s at 10 bits per byte, and its share of the line).

    .venv/bin/python bench/bridge.py [--seconds S] [--all]

The last line printed is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != ROOT / "bench"]  # bench/sim.py shadows sim/
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from nullmodem import NullModem  # noqa: E402

from server import bus, schema  # noqa: E402
from server.vehicle import nmea  # noqa: E402
from server.vehicle.board import Board  # noqa: E402
from server.vehicle.runtime import start_vehicle  # noqa: E402
from server.vehicle.serial_plant import SerialPlant  # noqa: E402


class MeasuredPlant(SerialPlant):
    """The real serial plant, also recording each step's measurement age and each ack's round trip."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self.ages_ms: list[float] = []
        self.rtts_s: list[float] = []
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    def measure(self):  # type: ignore[no-untyped-def]
        sample = super().measure()
        if self._age_ms is not None:
            self.ages_ms.append(self._age_ms)
        return sample

    def _on_message(self, msg: nmea.Message, arrival_s: float) -> None:
        before = self._rtt_s
        super()._on_message(msg, arrival_s)
        if isinstance(msg, nmea.Ack) and self._rtt_s is not before:
            self.rtts_s.append(self._rtt_s)  # type: ignore[arg-type]


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def run_case(name: str, baud: int | None, seconds: float, port: int) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as folder:
        modem = NullModem(Path(folder), baud=baud)
        board = Board(modem.board_path, baud=baud or 115200, seed=5)
        records: list[schema.Telemetry] = []
        with bus.open_session(bus.ZenohOptions(listen=(f"tcp/127.0.0.1:{port}",))) as session:
            sub = session.declare_subscriber(schema.telemetry_key("bench"), lambda s: records.append(
                schema.Telemetry.model_validate_json(bus.payload_bytes(s))))
            plant = MeasuredPlant(modem.host_path, baud=baud or 115200, connect_timeout_s=5.0)
            fleet = start_vehicle(session, "bench", plant, ref_yaw_rad=math.radians(20.0))
            board.start()
            time.sleep(1.0)  # start-up (the first records hold until the board's first tick): not measured
            skip_ages, skip_rtts, skip_misses = len(plant.ages_ms), len(plant.rtts_s), fleet.scheduler.misses
            holds0 = plant.stale_holds
            bytes0, t0 = modem.delivered["to_host"], time.monotonic()
            time.sleep(seconds)
            span = time.monotonic() - t0
            to_host = modem.delivered["to_host"] - bytes0
            fleet.stop()
            sub.undeclare()
            board.stop()
        modem.close()
    ages, rtts = plant.ages_ms[skip_ages:], [r * 1000.0 for r in plant.rtts_s[skip_rtts:]]
    link = records[-1].link if records else None
    bits_s = to_host * 10.0 / span
    return {
        "case": name, "baud": baud, "steps": len(ages), "records": len(records),
        "deadline_misses": fleet.scheduler.misses - skip_misses,
        "age_ms_p50": round(_pct(ages, 50), 2), "age_ms_p99": round(_pct(ages, 99), 2),
        "age_ms_max": round(max(ages, default=math.nan), 2),
        "stale_steps": sum(a > plant.stale_ms for a in ages),
        "rtt_ms_p50": round(_pct(rtts, 50), 2), "rtt_ms_p99": round(_pct(rtts, 99), 2),
        "board_to_host_bit_s": round(bits_s), "line_load": round(bits_s / baud, 3) if baud else None,
        "timeouts": link.timeouts if link else None, "stale_holds": plant.stale_holds - holds0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="measured span per case (default 30 s)")
    ap.add_argument("--all", action="store_true", help="also 19200 and 9600 baud")
    args = ap.parse_args()
    from support import free_port

    cases: list[tuple[str, int | None]] = [("pty", None), ("115200", 115200), ("38400", 38400)]
    if args.all:
        cases += [("19200", 19200), ("9600", 9600)]
    results = {}
    for name, baud in cases:
        r = {**run_case(name, baud, args.seconds, free_port()), "loadavg_1min": round(os.getloadavg()[0], 2)}
        results[name] = r
        print(json.dumps(r), flush=True)
    base = results["pty"]
    ratios = {f"{k}_{name}_vs_pty": round(float(r[k]) / float(base[k]), 2)  # type: ignore[arg-type]
              for name, r in results.items() if name != "pty" for k in ("age_ms_p50", "rtt_ms_p50")}
    print(json.dumps({"bench": "bridge", "seconds": args.seconds, "loadavg_1min": round(os.getloadavg()[0], 2),
                      "cases": results, "ratios": ratios}))


if __name__ == "__main__":
    main()
