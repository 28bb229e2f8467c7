"""Broker connection settings, parsed from one URL (``HIL_MQTT_URL``).

No URL means no broker: every part of ``hil.mqtt`` then turns into a no-op, so the
embedded single-process service runs without Mosquitto.
"""

from __future__ import annotations

import itertools
import os
import re
from urllib.parse import unquote, urlsplit

from pydantic import BaseModel, ConfigDict, Field, field_validator

ENV_VAR = "HIL_MQTT_URL"
DEFAULT_PORT = 1883

_CLIENT_ID_PREFIX = re.compile(r"^[A-Za-z0-9_.-]{1,40}$")
_client_serial = itertools.count(1)


class MqttSettingsError(ValueError):
    """A broker URL or setting that cannot be used; the message names the field."""


class MqttSettings(BaseModel):
    """Where the broker is and how to log in.

    ``host is None`` means disabled (no broker configured).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    host: str | None = None
    port: int = Field(DEFAULT_PORT, ge=1, le=65535)
    username: str | None = None
    password: str | None = None
    client_id_prefix: str = "bicycle-hil"
    # MQTT keep-alive in seconds: the broker publishes a will after ~1.5x this of silence
    # (a killed process whose socket the kernel closes triggers the will at once).
    keepalive: int = Field(30, ge=1, le=65535)
    connect_timeout: float = Field(5.0, gt=0)

    @field_validator("client_id_prefix")
    @classmethod
    def _prefix_ok(cls, v: str) -> str:
        if not _CLIENT_ID_PREFIX.match(v):
            raise ValueError("client_id_prefix must be 1-40 characters of [A-Za-z0-9_.-]")
        return v

    @property
    def enabled(self) -> bool:
        return self.host is not None

    @classmethod
    def disabled(cls) -> MqttSettings:
        return cls()

    @classmethod
    def from_url(cls, url: str | None, **overrides: object) -> MqttSettings:
        """``mqtt://[user[:password]@]host[:port][?client_id_prefix=..&keepalive=..]``.

        ``None`` or an empty string gives disabled settings.
        """
        if url is None or not url.strip():
            return cls.model_validate(overrides)
        parts = urlsplit(url.strip())
        if parts.scheme != "mqtt":
            raise MqttSettingsError(
                f"{ENV_VAR}: scheme must be 'mqtt' (TLS is not supported), got {parts.scheme!r}"
            )
        if not parts.hostname:
            raise MqttSettingsError(f"{ENV_VAR}: host is missing in {url!r}")
        if parts.path not in ("", "/"):
            raise MqttSettingsError(f"{ENV_VAR}: path is not allowed, got {parts.path!r}")
        try:
            port = parts.port or DEFAULT_PORT
        except ValueError as e:
            raise MqttSettingsError(f"{ENV_VAR}: port is not valid: {e}") from None
        fields: dict[str, object] = {
            "host": parts.hostname,
            "port": port,
            "username": unquote(parts.username) if parts.username else None,
            "password": unquote(parts.password) if parts.password else None,
        }
        allowed_query = {"client_id_prefix", "keepalive", "connect_timeout"}
        for item in filter(None, parts.query.split("&")):
            key, sep, value = item.partition("=")
            if not sep or key not in allowed_query:
                raise MqttSettingsError(
                    f"{ENV_VAR}: query parameter {key!r} is not one of {sorted(allowed_query)}"
                )
            fields[key] = unquote(value)
        fields.update(overrides)
        try:
            return cls.model_validate(fields)
        except ValueError as e:
            raise MqttSettingsError(f"{ENV_VAR}: {e}") from None

    @classmethod
    def from_env(cls, env: dict[str, str] | None = None, **overrides: object) -> MqttSettings:
        source = os.environ if env is None else env
        return cls.from_url(source.get(ENV_VAR), **overrides)

    def client_id(self, role: str) -> str:
        """A client id unique per process and call (``prefix-role-pid-n``).

        A broker disconnects the older of two clients sharing an id, so the pid and a
        per-process serial are part of it.
        """
        return f"{self.client_id_prefix}-{role}-{os.getpid()}-{next(_client_serial)}"

    def redacted_url(self) -> str:
        if not self.enabled:
            return "(disabled)"
        user = f"{self.username}:***@" if self.username else ""
        return f"mqtt://{user}{self.host}:{self.port}"
