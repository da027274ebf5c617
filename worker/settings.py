"""The one settings object of the service, read from ``SELFSAMPLE_*`` variables.

The API process, every RQ worker (on any machine) and ``selfsample serve``
read the same variables, so a deployment is described once, in the
environment (or a ``.env`` file), and a worker started with the standard
``rq worker`` command sees exactly what the API sees.
"""

from __future__ import annotations

import ipaddress
import re
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, SecretStr, ValidationError, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict


class Settings(BaseSettings):
    """Service configuration; every field is ``SELFSAMPLE_<NAME>`` in the environment."""

    model_config = SettingsConfigDict(env_prefix="SELFSAMPLE_", env_file=".env", extra="ignore", frozen=True)

    redis_url: str | None = Field(
        None,
        description="Redis holding the queue and the job records; unset: `serve` embeds one",
    )
    redis_prefix: str = Field("selfsample", description="prefix of this service's Redis keys")
    storage_url: str = Field(
        "./data/jobs", description="where job files live: a path, file:///path or s3://bucket/prefix"
    )
    work_dir: Path = Field(Path("./data/work"), description="local scratch space of a worker (inputs, checkpoints)")
    data_dir: Path = Field(Path("./data"), description="where `serve` keeps the embedded Redis's files")
    api_keys: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="accepted X-API-Key values, comma separated"
    )
    admin_keys: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="operator X-API-Key values, comma separated: valid keys that see and manage "
        "every key's jobs (the others see only their own)",
    )
    allow_anonymous: bool = Field(False, description="run the API without keys (single-machine use only)")
    max_upload_bytes: int = Field(512 * 1024 * 1024, ge=1, description="largest accepted upload")
    max_points: int = Field(10_000_000, ge=2, description="most points accepted in an input scan")
    max_output_points: int = Field(20_000_000, ge=1, description="most points a job may ask for")
    max_active_jobs_per_key: int = Field(
        32, ge=0, description="queued + running jobs one API key may have at once (0: no limit)"
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="browser origins allowed to call the API from other sites, comma separated "
        "(empty: none; the dashboard is same-origin and needs none)",
    )
    job_timeout: int = Field(12 * 3600, ge=1, description="seconds a job may run before RQ kills it (not RQ's 180 s)")
    queue_name: str = Field("selfsample", description="the RQ queue jobs go to")
    device: Literal["auto", "cpu", "cuda"] = Field(
        "auto", description="device a worker trains on when a job says `auto`"
    )
    checkpoint_interval: int = Field(200, ge=1, description="iterations between engine checkpoints")
    job_nice: int = Field(
        19,
        ge=0,
        le=19,
        description="niceness a job's process adds to its own (Unix): training yields the cores to the API "
        "whenever it has requests to answer, and takes them back when it has none (0: same priority)",
    )
    checkpoint_sync_seconds: float = Field(
        20.0, ge=0, description="least seconds between two checkpoint uploads to storage"
    )
    progress_interval: float = Field(0.25, ge=0, description="least seconds between two progress writes to Redis")
    cancel_poll_seconds: float = Field(0.5, ge=0, description="least seconds between two reads of a job's cancel flag")
    job_monitoring_interval: int = Field(10, ge=1, description="seconds between a worker's heartbeats while a job runs")
    abandoned_grace: int = Field(
        30, ge=1, description="seconds past a missed heartbeat before a job counts as abandoned"
    )
    maintenance_interval: int = Field(30, ge=1, description="seconds between a worker's sweeps for abandoned jobs")
    max_retries: int = Field(3, ge=0, description="times a job whose worker died is re-queued")
    idempotency_ttl: int = Field(24 * 3600, ge=1, description="seconds an Idempotency-Key maps to its job")
    webhook_allowed_hosts: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="hosts a job's callback_url may name, comma separated: `station.lab`, "
        "`*.lab.example` (any subdomain), `*` (any host); empty: webhooks off",
    )
    webhook_allowed_networks: Annotated[list[ipaddress.IPv4Network | ipaddress.IPv6Network], NoDecode] = Field(
        default_factory=list,
        description="CIDR networks a callback_url may resolve to although they are not public "
        "(loopback, private, link-local ...), comma separated, e.g. `10.20.0.0/16`; empty: public addresses only",
    )
    webhook_allowed_ports: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: ["80", "443"],
        description="ports a callback_url may name, comma separated: `443`, `8000-8099`",
    )
    webhook_secret: SecretStr | None = Field(
        None, description="HMAC-SHA256 key that signs webhook deliveries (at least 16 characters)"
    )
    webhook_attempts: int = Field(4, ge=1, le=10, description="tries per webhook delivery")
    webhook_timeout: float = Field(
        5.0, gt=0, le=60, description="seconds each step of a webhook try (connect, send, answer) may take"
    )
    webhook_backoff: float = Field(
        1.0, ge=0, le=60, description="seconds before the second try; doubles for each later one"
    )

    retention_days: float = Field(
        7.0,
        ge=0,
        allow_inf_nan=False,
        description="days a finished job (its record and files) is kept after it finished; 0: kept until deleted",
    )
    gc_interval: int = Field(3600, ge=1, description="seconds between two retention sweeps by the workers")

    @field_validator("api_keys", "admin_keys", "cors_origins", "webhook_allowed_hosts", mode="before")
    @classmethod
    def _split_keys(cls, value: object) -> object:
        if isinstance(value, str):
            return [k.strip() for k in value.split(",") if k.strip()]
        return value

    @field_validator("webhook_allowed_networks", mode="before")
    @classmethod
    def _split_networks(cls, value: object) -> object:
        if isinstance(value, str):
            value = [n.strip() for n in value.split(",") if n.strip()]
        if isinstance(value, list):
            return [ipaddress.ip_network(n, strict=False) if isinstance(n, str) else n for n in value]
        return value

    @field_validator("webhook_allowed_ports", mode="before")
    @classmethod
    def _split_ports(cls, value: object) -> object:
        if isinstance(value, str | int):
            value = [p.strip() for p in str(value).split(",") if p.strip()]
        if isinstance(value, list):
            value = [str(p).replace(" ", "") for p in value]
            for item in value:
                m = re.fullmatch(r"(\d{1,5})(?:-(\d{1,5}))?", item)
                if m is None or not 1 <= int(m[1]) <= int(m[2] or m[1]) <= 65535:
                    raise ValueError(f"{item!r} is not a port (1-65535) or a range of ports like 8000-8099")
        return value

    def webhook_port_allowed(self, port: int) -> bool:
        """``port`` is one of ``webhook_allowed_ports`` (a port or a ``low-high`` range)."""
        for item in self.webhook_allowed_ports:
            low, _, high = item.partition("-")
            if int(low) <= port <= int(high or low):
                return True
        return False

    @model_validator(mode="after")
    def _webhooks_need_a_secret(self) -> Settings:
        """Refuse at start-up, in every process, to send webhooks nobody can verify."""
        if self.webhook_allowed_hosts:
            secret = self.webhook_secret.get_secret_value() if self.webhook_secret else ""
            if len(secret) < 16:
                raise ValueError(
                    "SELFSAMPLE_WEBHOOK_ALLOWED_HOSTS is set, so SELFSAMPLE_WEBHOOK_SECRET "
                    "must be set too, to at least 16 characters"
                )
        return self

    @property
    def auth_enabled(self) -> bool:
        return bool(self.api_keys or self.admin_keys)

    def to_env(self) -> dict[str, str]:
        """These settings as ``SELFSAMPLE_*`` variables, for processes started from this one."""
        env = {}
        for name in type(self).model_fields:
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, SecretStr):
                value = value.get_secret_value()
            if isinstance(value, bool):
                text = "true" if value else "false"
            elif isinstance(value, list):
                text = ",".join(map(str, value))
            else:
                text = str(value)
            env[f"SELFSAMPLE_{name.upper()}"] = text
        return env

    def webhook_budget(self) -> float:
        """Upper bound, in seconds, on one webhook delivery: every try and every wait between."""
        waits = sum(self.webhook_backoff * 2**i for i in range(self.webhook_attempts - 1))
        return self.webhook_attempts * self.webhook_timeout + waits

    def abandoned_after(self) -> int:
        """Upper bound, in seconds, between a worker's death and its job being re-queued."""
        return self.job_monitoring_interval + self.abandoned_grace + self.maintenance_interval


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """Settings from the environment, read once per process."""
    return Settings()


def describe_invalid_settings(exc: ValidationError) -> str:
    """One line naming each bad environment variable, for a command to print instead of a traceback."""
    return "; ".join(f"SELFSAMPLE_{'.'.join(map(str, e['loc'])).upper()}: {e['msg']}" for e in exc.errors())
