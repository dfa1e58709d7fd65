"""``glider up`` and ``glider serve`` as real processes: the dashboard link, the token, a clean shutdown."""
from __future__ import annotations

import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx2 as httpx
import pytest
from support import free_port

pytestmark = pytest.mark.timeout(90)

GLIDER = shutil.which("glider") or str(Path(sys.executable).with_name("glider"))
LINK = re.compile(r"dashboard: (http://127\.0\.0\.1:(\d+)/#token=(\S+))")
GIVEN = re.compile(r"dashboard: http://127\.0\.0\.1:(\d+)/ .*")  # a token given by file or env: not printed


def read_link(proc: subprocess.Popen[str], pattern: re.Pattern[str] = LINK,
              timeout_s: float = 40.0) -> re.Match[str]:
    """The dashboard line of the process's stdout (printed once uvicorn listens); a thread keeps reading."""
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True).start()  # type: ignore[union-attr]
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            line = lines.get(timeout=0.5)
        except queue.Empty:
            continue
        seen.append(line)
        if m := pattern.search(line):
            return m
    raise AssertionError(f"no dashboard link printed; stdout so far: {seen!r}")


def stop(proc: subprocess.Popen[str]) -> int:
    os.killpg(proc.pid, signal.SIGTERM)
    return proc.wait(20)


def test_glider_up_prints_a_link_with_a_generated_token_and_serves_its_fleet(tmp_path: Path) -> None:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if k != "GLIDER_TOKEN"} | {"GLIDER_DATA": str(tmp_path),
                                                                           "GLIDER_RERUN": "off"}
    proc = subprocess.Popen([GLIDER, "up", "--gliders", "2", "--port", str(port),
                             "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env,
                            start_new_session=True)
    try:
        m = read_link(proc)
        assert int(m.group(2)) == port
        token = m.group(3)
        assert len(token) >= 24
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0) as http:
            deadline = time.monotonic() + 20
            while {g["glider"] for g in http.get("/api/gliders").json()} != {"sg-001", "sg-002"}:
                assert time.monotonic() < deadline, "the two simulated gliders never appeared"
                time.sleep(0.1)
            body = {"w1": 1.0, "w2": 0.25}
            assert http.put("/api/gliders/sg-002/weights", json=body).status_code == 401
            r = http.put("/api/gliders/sg-002/weights", json=body, headers={"Authorization": f"Bearer {token}"})
            assert r.status_code == 200 and r.json()["changes"]["w2"]["new"] == 0.25
            assert http.get("/").status_code == 200 and http.get("/docs").status_code == 200
    finally:
        assert stop(proc) == 0, "SIGTERM shuts glider up down cleanly"


def test_glider_serve_takes_the_token_from_the_environment(tmp_path: Path) -> None:
    port = free_port()
    args = [GLIDER, "serve", "--port", str(port), "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env={**os.environ, "GLIDER_TOKEN": "from-the-environment",
                                 "GLIDER_DATA": str(tmp_path)},
                            start_new_session=True)
    try:
        line = read_link(proc, GIVEN).group(0)
        assert "from-the-environment" not in line, "a given token is not printed"
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0) as http:
            assert http.get("/api/health").json()["status"] == "ok"
            assert http.get("/api/gliders").json() == []
            auth = {"Authorization": "Bearer from-the-environment"}
            assert http.put("/api/gliders/nobody/manual", json={"u_m": 0.0}, headers=auth).status_code == 404
    finally:
        assert stop(proc) == 0
