"""The ``cluster:`` block of the service config (absent = one instance, nothing shared)."""

from __future__ import annotations

import os
import secrets
import socket

from pydantic import BaseModel, ConfigDict, Field, model_validator


def default_instance_id() -> str:
    # Unique per process start: a restarted instance must not mistake its old leases for
    # its own (it acquires them again, with a new fencing number).
    return f"{socket.gethostname()[:80]}-{os.getpid()}-{secrets.token_hex(3)}"


class ClusterSettings(BaseModel):
    """Several instances on one PostgreSQL: sensor leases, fencing, shared poses."""

    model_config = ConfigDict(extra="forbid")

    instance_id: str = Field(
        default_factory=default_instance_id,
        min_length=1,
        max_length=128,
        description="This instance's name in the lease table (default: host-pid-random).",
    )
    advertise_url: str | None = Field(
        default=None,
        description="Base URL other instances forward commands to (e.g. `http://10.0.0.5:8350`); "
        "default `http://<http.host>:<bound port>`.",
    )
    lease_s: float = Field(
        default=3.0, gt=0.5, le=60, description="A sensor lease lasts this long unless renewed."
    )
    renew_every_s: float = Field(
        default=0.5, gt=0, le=10, description="How often leases and the heartbeat are renewed."
    )
    fence_margin_s: float = Field(
        default=0.75,
        gt=0,
        description="An instance stops sending to a sensor this long before its lease could "
        "expire (by its own monotonic clock): covers clock-rate drift and one request in flight.",
    )

    forward_timeout_s: float = Field(
        default=2.0,
        gt=0,
        le=30,
        description="A command sent to an instance that does not poll the sensor is forwarded "
        "to the one that does; without its answer within this long the caller gets a 503.",
    )

    @model_validator(mode="after")
    def _timing(self) -> ClusterSettings:
        if self.fence_margin_s + self.renew_every_s >= self.lease_s:
            raise ValueError("lease_s must exceed renew_every_s + fence_margin_s")
        return self
