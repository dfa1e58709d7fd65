"""Token hygiene (issue 11, item 10): a token file and GLIDER_TOKEN are the normal ways, ``--token`` warns,
short tokens are refused, and the token never reaches a log line (checked on a real ``glider serve``'s output)."""
from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
from pathlib import Path

import httpx2 as httpx
import pytest
from support import free_port, wait_for
from test_api_cli import GIVEN, GLIDER

from server.cli.serve import add_service_arguments, settings_from_args
from server.service.settings import MIN_TOKEN_CHARS

pytestmark = pytest.mark.timeout(90)

SECRET = "file-token-4f8a2c9e1b7d"


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_service_arguments(parser)
    return parser.parse_args(argv)


def test_the_token_comes_from_a_file_or_the_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GLIDER_TOKEN", "environment-token-0123")
    assert settings_from_args(_args()).token.get_secret_value() == "environment-token-0123"
    f = tmp_path / "token"
    f.write_text(SECRET + "\n")
    s = settings_from_args(_args("--token-file", str(f)))
    assert s.token.get_secret_value() == SECRET and not s.token_generated, "the file wins over the environment"
    monkeypatch.delenv("GLIDER_TOKEN")
    assert settings_from_args(_args()).token_generated


def test_token_on_the_command_line_warns_without_showing_it(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        s = settings_from_args(_args("--token", SECRET))
    assert s.token.get_secret_value() == SECRET
    assert any("--token-file" in r.getMessage() for r in caplog.records), "the warning names the better ways"
    assert SECRET not in caplog.text


@pytest.mark.parametrize("source", ["flag", "file", "env"])
def test_a_short_token_is_refused_without_echoing_it(source: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                     caplog: pytest.LogCaptureFixture) -> None:
    short = "k7" * ((MIN_TOKEN_CHARS - 1) // 2)
    f = tmp_path / "token"
    f.write_text(short)
    monkeypatch.delenv("GLIDER_TOKEN", raising=False)
    argv = {"flag": ["--token", short], "file": ["--token-file", str(f)], "env": []}[source]
    if source == "env":
        monkeypatch.setenv("GLIDER_TOKEN", short)
    with caplog.at_level(logging.ERROR):
        s = settings_from_args(_args(*argv))
    assert s.token is not None and s.token.get_secret_value() != short, "the weak token is never used"
    assert s.token_generated and len(s.token.get_secret_value()) >= MIN_TOKEN_CHARS, "a strong one replaces it"
    assert f"at least {MIN_TOKEN_CHARS} characters" in caplog.text and short not in caplog.text


def test_an_unreadable_token_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="cannot read the token file"):
        settings_from_args(_args("--token-file", str(tmp_path / "missing")))


def test_glider_serve_never_writes_the_token_to_its_output(tmp_path: Path) -> None:
    """A real `glider serve` with a token file: reads, good and bad writes, a refused Host; then nothing it
    printed or logged (stdout and stderr, INFO level with uvicorn's access log) holds the token."""
    token_file = tmp_path / "token"
    token_file.write_text(SECRET + "\n")
    token_file.chmod(0o600)
    port, out_path = free_port(), tmp_path / "output.log"
    env = {k: v for k, v in os.environ.items() if k != "GLIDER_TOKEN"}
    with out_path.open("w") as out:
        proc = subprocess.Popen([GLIDER, "serve", "--port", str(port), "--token-file", str(token_file),
                                 "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"], stdout=out,
                                stderr=subprocess.STDOUT, text=True, env=env, start_new_session=True)
        try:
            wait_for(lambda: GIVEN.search(out_path.read_text()), 40.0, "the dashboard line")
            with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0) as http:
                good = {"Authorization": f"Bearer {SECRET}"}
                assert http.put("/api/gliders/nobody/manual", json={"u_m": 0.0}, headers=good).status_code == 404
                bad = {"Authorization": f"Bearer {SECRET[:-1]}"}
                assert http.put("/api/gliders/nobody/manual", json={"u_m": 0.0}, headers=bad).status_code == 401
                assert http.put("/api/gliders/x/weights", content=b"{", headers=good).status_code in (404, 422)
                assert http.get("/api/health", headers={"Host": "evil.example"}).status_code == 400
                assert http.get("/api/health").status_code == 200
        finally:
            os.killpg(proc.pid, signal.SIGTERM)
            assert proc.wait(20) == 0
    everything = out_path.read_text()
    assert "GET /api/health" in everything and "refused a request for Host" in everything, "the logs are here"
    assert SECRET not in everything
