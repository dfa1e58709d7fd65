"""The long schemathesis run over ``/openapi.json`` against ``glider up`` (the short one is in the test suite).

``glider up --gliders 2`` (the service and two real simulated vehicles, token from a file) is fuzzed by
``schemathesis run --checks all`` in every phase (coverage, fuzzing, stateful) with ``--max-examples`` cases per
operation (default 300). The figures that matter are counts, not times: server errors (any 5xx) and responses
that violate the schema (status code, content type, headers or body not as documented), which must both be 0.

Run: ``.venv/bin/python bench/fuzz_api.py [--max-examples 300] [--seed S]``; the last line is one JSON object.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOKEN = "fuzz-bench-token-0123456789"
SERVER_ERRORS = {"ST101"}  # schemathesis' failure code of a 5xx answer
# ST102-ST110: a response not as documented (status code, content type, headers, body, JSON, discriminator)
SCHEMA_VIOLATIONS = {f"ST1{i:02d}" for i in range(2, 11)}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> None:
    import httpx2 as httpx

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-examples", type=int, default=300)
    ap.add_argument("--seed", type=int, default=None)
    args = ap.parse_args()

    work = Path(tempfile.mkdtemp())
    (work / "token").write_text(TOKEN)
    port = free_port()
    system = subprocess.Popen([str(ROOT / ".venv/bin/glider"), "--log-level", "ERROR", "up", "--gliders", "2",
                               "--port", str(port), "--token-file", str(work / "token")],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if len(httpx.get(f"{url}/api/gliders").json()) == 2:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise SystemExit("glider up did not come up")
            time.sleep(0.2)
        schemathesis = Path(sys.executable).with_name("schemathesis")
        seed = ["--seed", str(args.seed)] if args.seed is not None else []
        t0 = time.perf_counter()
        proc = subprocess.run([str(schemathesis), "run", f"{url}/openapi.json", "-H",
                               f"Authorization: Bearer {TOKEN}", "--checks", "all", "--workers", "1",
                               "--max-examples", str(args.max_examples),
                               "--report", "json", "--report-json-path", str(work / "report.json"), *seed],
                              cwd=work, capture_output=True, text=True)
        elapsed = time.perf_counter() - t0
    finally:
        os.killpg(system.pid, signal.SIGTERM)
        system.wait(30)
    report = json.loads((work / "report.json").read_text())
    codes = collections.Counter(f.get("code", "?") for f in report["failures"])
    if report["failures"] or report["errors"]:
        print(proc.stdout[-6000:])
    print(json.dumps({
        "bench": "fuzz_api",
        "max_examples": args.max_examples,
        "seed": report["seed"],
        "operations": report["operations"]["tested"],
        "cases": report["test_cases"]["generated"],
        "server_errors": sum(n for c, n in codes.items() if c in SERVER_ERRORS),
        "schema_violations": sum(n for c, n in codes.items() if c in SCHEMA_VIOLATIONS),
        "other_failures": {c: n for c, n in codes.items() if c not in SERVER_ERRORS | SCHEMA_VIOLATIONS},
        "errors": len(report["errors"]),
        "running_time_s": round(elapsed, 1),
    }))


if __name__ == "__main__":
    main()
