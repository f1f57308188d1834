"""Service configuration: one ``Settings`` class, read from the environment.

Every variable has the ``CANOPY_`` prefix except ``DATABASE_URL``, which keeps the name that
every PostgreSQL tool already understands.

=====================  ==========================  =============================================
variable               default                     meaning
=====================  ==========================  =============================================
``CANOPY_HOME``        ``./.canopy``               data folder: embedded PostgreSQL, archive, runs
``DATABASE_URL``       unset                       any PostgreSQL/TimescaleDB; unset = embedded
``CANOPY_ARCHIVE_DIR`` ``$CANOPY_HOME/archive``    content-addressed MCAP archive (local folder)
``CANOPY_ARCHIVE_URL`` unset                       ``s3://bucket[/prefix]``: archive in an S3 store
``CANOPY_S3_ENDPOINT_URL`` unset                   S3-compatible server (MinIO...); unset = AWS
``CANOPY_S3_REGION``   unset                       signing region; unset = boto3's, else us-east-1
``CANOPY_S3_CACHE_DIR`` ``$CANOPY_HOME/s3-cache``  local copies of S3 objects read, temp files
``CANOPY_S3_CACHE_MAX_GB`` unset                   cap of that cache (least recently read out)
``CANOPY_ZENOH_LISTEN`` ``[]``                     Zenoh endpoints to listen on (JSON list)
``CANOPY_ZENOH_CONNECT`` ``[]``                    Zenoh endpoints to connect to (JSON list)
``CANOPY_ZENOH_MODE``  ``peer``                    ``peer`` or ``client``
``CANOPY_PROFILE``     ``production``              ``production`` or ``demo`` (demo users allowed)
``CANOPY_AUDIT_ANCHOR_S`` ``3600``                 seconds between audit-head anchors by the API server; 0: none
=====================  ==========================  =============================================

S3 credentials come from boto3's own chain (``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``,
``~/.aws/credentials``, instance roles); they are never part of ``Settings``.
"""

from __future__ import annotations

import os
import re
from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import AliasChoices, Field, ValidationError, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict, SettingsError

from .errors import ConfigError


class Settings(BaseSettings):
    """Canopy settings; construct with keyword overrides in tests."""

    model_config = SettingsConfigDict(env_prefix="CANOPY_", extra="forbid", frozen=True)

    home: Path = Field(default=Path(".canopy"), description="data folder")
    database_url: str | None = Field(
        default=None,
        validation_alias=AliasChoices("DATABASE_URL", "database_url"),
        description="SQLAlchemy/libpq URL of an external PostgreSQL; None starts the embedded server",
    )
    archive_dir: Path | None = Field(default=None, description="MCAP archive folder")
    archive_url: str | None = Field(
        default=None, description="s3://bucket[/prefix] of an S3-compatible archive; None = the local folder")
    s3_endpoint_url: str | None = Field(default=None, description="S3-compatible server URL; None = AWS S3")
    s3_region: str | None = Field(default=None, description="S3 signing region")
    s3_cache_dir: Path | None = Field(default=None, description="local read cache of the S3 archive")
    s3_cache_max_gb: float | None = Field(default=None, gt=0, description="cap of the S3 read cache [GB]; None = none")
    zenoh_mode: Literal["peer", "client"] = "peer"
    zenoh_listen: list[str] = Field(default_factory=list)
    zenoh_connect: list[str] = Field(default_factory=list)
    audit_anchor_s: float = Field(default=3600.0, ge=0, description="seconds between the API server's anchors "
                                  "of the audit log's head in the archive (backend.audit.anchor); 0: never")
    profile: Literal["production", "demo"] = Field(
        default="production",
        description="demo: 'canopy serve' makes the demo users (printed passwords); production refuses to "
                    "start while an enabled demo user exists (backend.auth.check_no_demo_users)")
    viewer_url: str = Field(
        default="http://127.0.0.1:8080",
        description="base URL of the 3D view ('canopy view', a separate process) that the web pages link to")

    @field_validator("database_url")
    @classmethod
    def _check_url(cls, v: str | None) -> str | None:
        if v is None or v == "":
            return None
        if not v.startswith(("postgresql://", "postgresql+psycopg://", "postgres://")):
            raise ValueError(
                "DATABASE_URL must be a PostgreSQL URL (postgresql://user:password@host:port/database), "
                "or unset for the embedded server"
            )
        return v

    @field_validator("archive_url", "s3_endpoint_url", "s3_region")
    @classmethod
    def _empty_is_unset(cls, v: str | None) -> str | None:
        return None if v is None or v.strip() == "" else v.strip()

    @field_validator("viewer_url")
    @classmethod
    def _check_viewer_url(cls, v: str) -> str:
        v = v.strip()
        if not v.startswith(("http://", "https://")) or len(v) < 9:
            raise ValueError(f"expected an http:// or https:// URL of the 3D view, found {v!r}")
        return v.rstrip("/")

    @property
    def home_dir(self) -> Path:
        return self.home.expanduser().resolve()

    @property
    def pg_dir(self) -> Path:
        return self.home_dir / "pg"

    @property
    def archive_path(self) -> Path:
        return (self.archive_dir or self.home_dir / "archive").expanduser().resolve()

    @property
    def s3_cache_path(self) -> Path:
        return (self.s3_cache_dir or self.home_dir / "s3-cache").expanduser().resolve()


def env_name(field: str) -> str:
    """The environment variable of a settings field (``database_url`` -> ``DATABASE_URL``)."""
    return "DATABASE_URL" if field.lower() == "database_url" else f"CANOPY_{field.upper()}"


def _shown(value: object) -> str:
    """A value as the error shows it, with any URL password masked."""
    text = value if isinstance(value, str) else repr(value)
    text = re.sub(r"(://[^:/@\s]*:)[^@/\s]+@", r"\1***@", text)
    return repr(text) if len(text) <= 200 else repr(text[:200] + "...")


def _allowed(err: dict) -> str:
    msg = str(err.get("msg", "invalid value"))
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
        # our validators name the variable themselves; the line names it already
        for prefix in ("DATABASE_URL ",):
            if msg.startswith(prefix):
                msg = msg[len(prefix):]
    elif err.get("type") in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}[err["type"]]
        bound = next(iter((err.get("ctx") or {"": "?"}).values()))
        msg = f"expected a number {op} {bound}"
    elif msg.startswith("Input should be "):
        msg = "expected " + msg[len("Input should be "):]
    return msg


def format_settings_error(exc: ValidationError | SettingsError) -> str:
    """One line per bad setting: ``VARIABLE='value': what is allowed``."""
    if isinstance(exc, SettingsError):  # pydantic-settings could not decode a value (JSON lists)
        m = re.search(r'field "(\w+)"', str(exc))
        field = m.group(1) if m else "?"
        var = env_name(field)
        value = os.environ.get(var, os.environ.get(var.lower(), ""))
        kind = "a JSON list of strings, e.g. '[\"tcp/127.0.0.1:7447\"]'" if field.startswith("zenoh_") else "valid JSON"
        return f"{var}={_shown(value)}: expected {kind}"
    lines = []
    for err in exc.errors():
        loc = err.get("loc") or ("?",)
        field = str(loc[0])
        where = env_name(field) + "".join(f"[{x}]" for x in loc[1:])
        lines.append(f"{where}={_shown(err.get('input'))}: {_allowed(err)}")
    return "\n".join(lines)


def load_settings(**overrides) -> Settings:
    """``Settings(**overrides)`` read from the environment, with errors made for users.

    Raises
    ------
    backend.errors.ConfigError
        One line per bad variable, naming it, the value found and what is allowed.
    """
    try:
        return Settings(**overrides)
    except (ValidationError, SettingsError) as exc:
        raise ConfigError(format_settings_error(exc)) from None


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings, read once from the environment (see :func:`load_settings`)."""
    return load_settings()
