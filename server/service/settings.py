"""Process settings of the operator service (pydantic-settings, environment prefix ``GLIDER_``).

One ``Settings`` value is built by the CLI and passed down explicitly (never imported as a global). The write
token is a ``SecretStr``: it never appears in a repr or a log line, a token shorter than ``MIN_TOKEN_CHARS`` is
refused, and the service refuses to start without one (``glider serve``/``glider up`` take it from
``--token-file`` or ``GLIDER_TOKEN``, or generate one and print the dashboard link).

``allowed_hosts`` are the names the service answers to: the ``Host`` of every request and the ``Origin`` of
every stream must be one of them (loopback names by default), so that a page elsewhere in the operator's
browser, or a DNS-rebound name, cannot read the streams.
"""
from __future__ import annotations

import secrets
from pathlib import Path

from pydantic import Field, PrivateAttr, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_WEB_DIR = Path(__file__).resolve().parents[2] / "web"
MIN_TOKEN_CHARS = 16
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")


class Settings(BaseSettings):
    """Operator service settings; every field can be set as ``GLIDER_<NAME>`` in the environment."""

    # hide_input_in_errors: a refused token must not be echoed into a traceback or a log.
    model_config = SettingsConfigDict(env_prefix="GLIDER_", env_nested_delimiter="__", extra="ignore",
                                      hide_input_in_errors=True)

    host: str = Field("127.0.0.1", description="bind address; loopback unless told otherwise")
    port: int = Field(8000, ge=0, le=65535, description="HTTP port (0 picks a free one)")
    token: SecretStr | None = Field(None, description="bearer token for every write; generated when unset")
    auth_file: Path | None = Field(None, description="users, roles and token hashes (glider user add); "
                                   "replaces the single token")
    helm_timeout_s: float = Field(120.0, gt=0.0, le=86_400.0,
                                  description="the helm is released after its holder is silent this long, s")
    web_dir: Path = Field(DEFAULT_WEB_DIR, description="the control panel's static files")
    ack_timeout_s: float = Field(2.0, gt=0.0, le=30.0, description="wait for a vehicle's ack before a 504, s")
    config_timeout_s: float = Field(1.0, gt=0.0, le=30.0, description="wait for a config query reply, s")
    stale_after_s: float = Field(1.0, gt=0.0, description="telemetry older than this marks a glider stale, s")
    ws_queue: int = Field(1024, ge=1, le=100_000, description="per WebSocket client queue; the oldest is dropped")
    ws_tick_s: float = Field(1.0, gt=0.0, description="interval of the stream's heartbeat message, s")
    cors_origins: list[str] = Field(default_factory=list,
                                    description="origins allowed to GET from here (e.g. the Rerun web viewer)")
    allowed_hosts: list[str] = Field(default_factory=lambda: list(LOOPBACK_NAMES),
                                     description="names (no port) accepted in Host and in a stream's Origin")
    max_gliders: int = Field(1024, ge=1, le=100_000, description="gliders the fleet view keeps at most")
    prune_after_s: float = Field(300.0, gt=0.0, description="forget a glider without liveliness or messages, s")
    record: bool = Field(True, description="record every dive into the data folder (glider serve, glider up)")
    data: Path = Field(Path("glider-data"), description="the recorder's data folder (catalog.sqlite, dives/)")
    rerun: str | None = Field(None, description="Rerun live: off|serve|spawn|connect URL (default per command)")
    rerun_grpc_port: int = Field(9876, ge=1, le=65535, description="Rerun gRPC port (--rerun serve, spawn)")
    rerun_web_port: int = Field(9090, ge=1, le=65535, description="Rerun web viewer port (--rerun serve)")
    _generated: bool = PrivateAttr(False)  # the token was made here (so it may be printed once), not given

    @field_validator("token")
    @classmethod
    def _long_enough(cls, token: SecretStr | None) -> SecretStr | None:
        if token is not None and len(token.get_secret_value()) < MIN_TOKEN_CHARS:
            raise ValueError(f"the token must have at least {MIN_TOKEN_CHARS} characters")  # never the token
        return token

    @field_validator("allowed_hosts")
    @classmethod
    def _names(cls, names: list[str]) -> list[str]:
        return [n.strip().lower().removeprefix("[").removesuffix("]") for n in names if n.strip()]

    def hosts(self) -> list[str]:
        """The allowed names, plus the bind address when it is one specific address (not 0.0.0.0 or ::)."""
        bind = self.host.removeprefix("[").removesuffix("]").lower()
        extra = [bind] if bind not in ("", "0.0.0.0", "::") and bind not in self.allowed_hosts else []
        return [*self.allowed_hosts, *extra]

    def with_token(self) -> Settings:
        """These settings, with a freshly generated token if none was given (and no auth file names users)."""
        if self.auth_file is not None or (self.token is not None and self.token.get_secret_value()):
            return self
        made = self.model_copy(update={"token": SecretStr(secrets.token_urlsafe(24))})
        made._generated = True
        return made

    @property
    def token_generated(self) -> bool:
        """True if :meth:`with_token` made the token (the operator has no other way to learn it)."""
        return self._generated

    def dashboard_url(self, port: int | None = None, *, with_token: bool = True, scheme: str = "http") -> str:
        """The panel's link carrying the token in the URL fragment (never sent to the server or its logs)."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        if ":" in host and not host.startswith("["):
            host = f"[{host}]"
        base = f"{scheme}://{host}:{port if port is not None else self.port}/"
        token = self.token.get_secret_value() if self.token is not None else ""
        return f"{base}#token={token}" if with_token else base
