"""The two seams between the runtime and its adapters.

* :class:`ControlPort` — what any input may ask of the service: activate a room, set an
  initial pose, feed odometry (plus the read-outs an output needs to label what it sends).
  REST, MQTT and any future adapter call these and nothing else that changes state.
* :class:`Output` — what the composition (``roompose serve``) runs beside the service: an
  adapter that reads the pose bus and reports its health generically, so ``/readyz`` and
  ``/metrics`` need no branch per output. An :data:`Input` that runs a task of its own
  (odometry from a CAN bus, a ROS 2 subscription) has the same shape and calls the
  :class:`ControlPort`; both are registered with ``Service.add_adapter``.

Nothing in ``runtime/`` imports an adapter; adapters import these protocols.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal, Protocol

from roompose.odomsg import OdometryFeedResult, OdometryInput

#: ``online`` (fresh poses), ``stale`` (connected, no recent pose) or ``offline`` (no session).
SensorHealth = Literal["online", "stale", "offline"]


@dataclass(frozen=True, slots=True)
class OutputStatus:
    """One output's health. ``connected`` gates readiness; ``counters`` become Prometheus
    counters ``roompose_{name}_{key}``; ``detail`` is the adapter's full status document."""

    connected: bool
    last_error: str | None = None
    counters: Mapping[str, float] = field(default_factory=dict)
    detail: Mapping[str, object] = field(default_factory=dict)


class Output(Protocol):
    """An adapter that carries poses out (MQTT today; ROS 2, OPC UA, a UDP telegram later)."""

    @property
    def name(self) -> str:
        """Short lowercase name: the ``/readyz`` key and the metric prefix."""
        ...

    async def start(self) -> None:
        """Prepare before :meth:`run` is scheduled (bounded; may do nothing)."""
        ...

    async def run(self) -> None:
        """Run until cancelled; report failures in :meth:`status`, do not raise them."""
        ...

    def status(self) -> OutputStatus: ...


#: An input adapter with a task of its own: composed, run and asked for status like an output.
Input = Output


class ControlPort(Protocol):
    """The narrow set of operations inputs may use (implemented by ``Service``)."""

    async def activate_room(self, sensor: str, ref: str) -> str:
        """Switch ``sensor`` to the stored room ``ID`` or ``ID@VERSION``; returns the ref."""
        ...

    async def set_initial_pose(
        self, sensor: str, x: float, y: float, theta: float,
        sigma_xy: float = 0.25, sigma_theta: float = 0.1,
    ) -> None:
        """Seed the tracker (metres / radians, room frame of the active room)."""
        ...

    def feed_odometry(self, sensor: str, samples: list[OdometryInput]) -> OdometryFeedResult:
        """Samples into the sensor's odometry buffer; never blocks."""
        ...

    def active_room(self, sensor: str) -> str | None:
        """The active room as ``ID@VERSION``, ``None`` without one (or for an unknown sensor)."""
        ...

    def sensor_health(self, sensor: str) -> SensorHealth: ...
