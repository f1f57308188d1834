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
=====================  ==========================  =============================================

S3 credentials come from boto3's own chain (``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``,
``~/.aws/credentials``, instance roles); they are never part of ``Settings``.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import AliasChoices, Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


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

    @field_validator("database_url")
    @classmethod
    def _check_url(cls, v: str | None) -> str | None:
        if v is None or v == "":
            return None
        if not v.startswith(("postgresql://", "postgresql+psycopg://", "postgres://")):
            raise ValueError(
                f"DATABASE_URL must be a PostgreSQL URL (postgresql://...), found {v.split(':', 1)[0]}://..."
            )
        return v

    @field_validator("archive_url", "s3_endpoint_url", "s3_region")
    @classmethod
    def _empty_is_unset(cls, v: str | None) -> str | None:
        return None if v is None or v.strip() == "" else v.strip()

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


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings, read once from the environment."""
    return Settings()
