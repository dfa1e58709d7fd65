"""Schemathesis over ``/openapi.json`` against the real service (uvicorn, a simulated glider on Zenoh).

Every check schemathesis has (``--checks all``: no 5xx, status codes, content types and bodies as documented,
invalid data refused, valid data accepted, auth enforced, ...) over every operation, in all its phases
(coverage, fuzzing, stateful). The default suite runs a short, seeded pass; ``bench/fuzz_api.py`` runs the long
one. The CLI runs in a temporary folder (it keeps a cache in its working directory).
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from support import free_port, wait_for
from test_hostile import ServiceThread

from server.bus import ZenohOptions, open_session
from server.service.app import create_app
from server.service.settings import Settings

pytestmark = pytest.mark.timeout(120)

TOKEN = "schemathesis-token-0123456789"
SCHEMATHESIS = shutil.which("schemathesis") or str(Path(sys.executable).with_name("schemathesis"))


def run_schemathesis(url: str, token: str, workdir: Path, *options: str) -> dict[str, Any]:
    """Run ``schemathesis run`` over ``url``/openapi.json; its JSON report (the console output if it fails)."""
    report = workdir / "report.json"
    proc = subprocess.run([SCHEMATHESIS, "run", f"{url}/openapi.json", "-H", f"Authorization: Bearer {token}",
                           "--checks", "all", "--workers", "1", "--report", "json", "--report-json-path",
                           str(report), *options], cwd=workdir, capture_output=True, text=True, timeout=600)
    if not report.exists():
        raise AssertionError(f"schemathesis wrote no report:\n{proc.stdout}\n{proc.stderr}")
    result: dict[str, Any] = json.loads(report.read_text())
    result["console"] = proc.stdout
    return result


@pytest.fixture(scope="module")
def service() -> Iterator[str]:
    from server.vehicle.runtime import start_fleet

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(ZenohOptions(listen=(endpoint,))) as service_bus, \
            open_session(ZenohOptions(connect=(endpoint,))) as vehicle_bus:
        fleet = start_fleet(vehicle_bus, ["fz"], scenario="calm", speed=1.0, seed=4)
        app = create_app(Settings(token=TOKEN), service_bus)  # type: ignore[arg-type]
        try:
            with ServiceThread(app, free_port()) as svc:
                import httpx2 as httpx

                wait_for(lambda: httpx.get(f"{svc.url}/api/gliders").json(), 20.0, "the glider")
                yield svc.url
        finally:
            fleet.stop()


def test_schemathesis_finds_no_server_error_and_no_schema_violation(service: str, tmp_path: Path) -> None:
    result = run_schemathesis(service, TOKEN, tmp_path, "--max-examples", "5", "--seed", "1")
    assert result["operations"]["tested"] == result["operations"]["total"] >= 10
    assert result["test_cases"]["generated"] > 200
    assert result["failures"] == [] and result["errors"] == [], result["console"]
    assert result["exit_code"] == 0, result["console"]
