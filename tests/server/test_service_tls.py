"""The service over HTTPS (uvicorn's own TLS, certificates made here), and the warning for clear text."""
from __future__ import annotations

import logging
import os
import signal
import ssl
import subprocess
import sys
from pathlib import Path

import httpx2 as httpx
import pytest
from support import free_port, wait_for
from test_secured_bus import make_pki

from server.cli.serve import warn_if_clear_text

pytestmark = pytest.mark.timeout(90)
ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(("host", "tls", "warned"), [
    ("127.0.0.1", False, False), ("localhost", False, False), ("::1", False, False), ("127.0.0.2", False, False),
    ("0.0.0.0", False, True), ("192.0.2.10", False, True), ("::", False, True), ("0.0.0.0", True, False),
])
def test_a_bind_beyond_loopback_without_tls_warns(caplog: pytest.LogCaptureFixture, host: str, tls: bool,
                                                   warned: bool) -> None:
    with caplog.at_level(logging.WARNING, logger="server.cli"):
        assert warn_if_clear_text(host, tls) is warned
    assert ("would travel in clear" in caplog.text) is warned


def test_the_service_serves_https_with_the_given_certificate(tmp_path: Path) -> None:
    make_pki(tmp_path / "tls")
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "server", "serve", "--port", str(port), "--zenoh-listen",
         f"tcp/127.0.0.1:{free_port()}", "--tls-cert", str(tmp_path / "tls/router.pem"),
         "--tls-key", str(tmp_path / "tls/router.key")],
        cwd=ROOT, env={**os.environ, "GLIDER_TOKEN": "tls-test-token-0123456789"}, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        trust = ssl.create_default_context(cafile=str(tmp_path / "tls/ca.pem"))
        with httpx.Client(base_url=f"https://127.0.0.1:{port}", verify=trust, timeout=5.0) as https:
            def health() -> bool:
                try:
                    return https.get("/api/health").status_code == 200
                except httpx.TransportError:
                    return False
            wait_for(health, 40.0, "the service over HTTPS")
        with pytest.raises(httpx.TransportError), httpx.Client(timeout=5.0) as plain:
            plain.get(f"http://127.0.0.1:{port}/api/health")
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
    assert f"https://127.0.0.1:{port}" in out and "would travel in clear" not in out
