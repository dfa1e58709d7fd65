"""Process settings of the operator service (pydantic-settings, environment prefix ``GLIDER_``).

One ``Settings`` value is built by the CLI and passed down explicitly (never imported as a global). The write
token is a ``SecretStr``: it never appears in a repr or a log line, and the service refuses to start without one
(``glider serve``/``glider up`` generate one when ``GLIDER_TOKEN`` is not set and print the dashboard link).
"""
from __future__ import annotations

import secrets
from pathlib import Path

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_WEB_DIR = Path(__file__).resolve().parents[2] / "web"


class Settings(BaseSettings):
    """Operator service settings; every field can be set as ``GLIDER_<NAME>`` in the environment."""

    model_config = SettingsConfigDict(env_prefix="GLIDER_", env_nested_delimiter="__", extra="ignore")

    host: str = Field("127.0.0.1", description="bind address; loopback unless told otherwise")
    port: int = Field(8000, ge=0, le=65535, description="HTTP port (0 picks a free one)")
    token: SecretStr | None = Field(None, description="bearer token for every write; generated when unset")
    web_dir: Path = Field(DEFAULT_WEB_DIR, description="the control panel's static files")
    ack_timeout_s: float = Field(2.0, gt=0.0, le=30.0, description="wait for a vehicle's ack before a 504, s")
    config_timeout_s: float = Field(1.0, gt=0.0, le=30.0, description="wait for a config query reply, s")
    stale_after_s: float = Field(1.0, gt=0.0, description="telemetry older than this marks a glider stale, s")
    ws_queue: int = Field(1024, ge=1, le=100_000, description="per WebSocket client queue; the oldest is dropped")
    ws_tick_s: float = Field(1.0, gt=0.0, description="interval of the stream's heartbeat message, s")
    cors_origins: list[str] = Field(default_factory=list,
                                    description="origins allowed to GET from here (e.g. the Rerun web viewer)")

    def with_token(self) -> Settings:
        """These settings, with a freshly generated token if none was given."""
        if self.token is not None and self.token.get_secret_value():
            return self
        return self.model_copy(update={"token": SecretStr(secrets.token_urlsafe(24))})

    def dashboard_url(self, port: int | None = None) -> str:
        """The panel's link carrying the token in the URL fragment (never sent to the server or its logs)."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        if ":" in host and not host.startswith("["):
            host = f"[{host}]"
        token = self.token.get_secret_value() if self.token is not None else ""
        return f"http://{host}:{port if port is not None else self.port}/#token={token}"
