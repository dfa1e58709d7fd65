"""``glider up`` recording with Rerun served on loopback, across a kill -9 and a restart; bad ``--rerun``."""
from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import httpx2 as httpx
import pytest
from support import free_port, wait_for
from test_api_cli import GIVEN, GLIDER, read_link

from server.records.rerun_live import RerunOptions, parse_rerun_arg

pytestmark = pytest.mark.timeout(150)


def listening(port: int) -> list[str]:
    """The local addresses listening on TCP ``port`` (from /proc/net/tcp and tcp6), e.g. ``["127.0.0.1"]``."""
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            for line in f.readlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                addr, hexport = local.split(":")
                if state == "0A" and int(hexport, 16) == port:
                    out.append(".".join(str(int(addr[i:i + 2], 16)) for i in (6, 4, 2, 0)) if len(addr) == 8
                               else addr)
    return out


def start_up(data: Path, port: int, grpc: int, web: int) -> subprocess.Popen[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("GLIDER_")}
    env["GLIDER_TOKEN"] = "cli-token-0123456789"
    return subprocess.Popen([GLIDER, "up", "--port", str(port), "--data", str(data), "--rerun-grpc-port",
                             str(grpc), "--rerun-web-port", str(web),
                             "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env,
                            start_new_session=True)


def test_glider_up_serves_rerun_on_loopback_and_keeps_its_dives_and_history_across_a_kill(tmp_path: Path) -> None:
    port, grpc, web = free_port(), free_port(), free_port()
    proc = start_up(tmp_path, port, grpc, web)
    url = f"http://127.0.0.1:{port}"
    auth = {"Authorization": "Bearer cli-token-0123456789"}
    try:
        read_link(proc, GIVEN)
        with httpx.Client(base_url=url, timeout=10.0) as http:
            info = http.get("/api/rerun").json()
            assert info["mode"] == "serve" and info["running"], info
            assert info["grpc_url"] == f"rerun+http://127.0.0.1:{grpc}/proxy"
            assert info["viewer_url"].startswith(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1")
            assert listening(grpc) == ["127.0.0.1"] and listening(web) == ["127.0.0.1"]
            page = httpx.get(info["viewer_url"], timeout=10.0)
            assert page.status_code == 200 and "<html" in page.text.lower()  # the viewer of the installed SDK
            wait_for(lambda: http.get("/api/dives").json(), 40.0, "the first dive in the catalog")
            first = http.get("/api/dives").json()[0]
            assert first["glider"] == "sg-001" and first["state"] == "recording"
            wait_for(lambda: http.put("/api/gliders/sg-001/weights", json={"w1": 1.0, "w2": 0.35},
                                      headers=auth).status_code == 200, 30.0, "a weights change")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        wait_for(lambda: not listening(grpc) and not listening(web), 10.0, "the rerun server to die with us")

        proc = start_up(tmp_path, port, grpc, web)
        read_link(proc, GIVEN)
        with httpx.Client(base_url=url, timeout=10.0) as http:
            old = http.get(f"/api/dives/{first['dive']}").json()
            assert old["dive"]["state"] == "interrupted" and old["meta"]["rows"] > 0
            assert [c["changes"]["w2"]["new"] for c in old["changes"]] == [0.35]
            assert [h["changes"]["w2"]["new"] for h in http.get("/api/history").json()] == [0.35]
            wait_for(lambda: len(http.get("/api/dives").json()) == 2, 40.0, "the new dive of the new vehicle")
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        assert proc.wait(30) == 0
    assert not listening(grpc) and not listening(web), "a clean stop stops the rerun server"


@pytest.mark.parametrize(("args", "message"), [
    (["connect"], "needs one URL"),
    (["serve", "rerun+http://x:1/proxy"], "takes no URL"),
    (["live"], "one of off, serve, spawn, connect"),
])
def test_bad_rerun_options_are_refused_clearly(args: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_rerun_arg(args)


def test_a_connect_url_must_be_a_rerun_url_and_the_memory_limit_non_zero() -> None:
    with pytest.raises(ValueError, match="must start with rerun"):
        RerunOptions(mode="connect", url="http://127.0.0.1:9876")
    with pytest.raises(ValueError, match="drops the recording headers"):
        RerunOptions(mode="serve", memory_limit="0B")


def test_glider_record_refuses_a_bad_rerun_option_with_its_reason(tmp_path: Path) -> None:
    out = subprocess.run([GLIDER, "record", "--data", str(tmp_path), "--rerun", "connect",
                          "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode != 0 and "--rerun connect needs one URL" in out.stderr
    time.sleep(0)  # nothing left running: the command never opened the data folder
    assert not (tmp_path / "dives").exists()
