"""Prometheus metrics of one service instance (its own registry, so apps in tests don't clash).

Histograms are observed as poses are produced; counters that other objects already keep
(sensor reconnects, ring drops, each output's) are read at scrape time by a collector, so there is one
source of truth for each number.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily
from prometheus_client.registry import Collector

from roompose.poses import SensorStatus
from roompose.runtime.ports import OutputStatus

LATENCY_BUCKETS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5)


@dataclass(frozen=True, slots=True)
class Snapshot:
    """The live numbers a scrape reads (each object keeps its own; this only collects)."""

    sensors: Mapping[str, SensorStatus]
    ws_clients: int
    worker_restarts: int
    adapters: Mapping[str, OutputStatus]


class _LiveCollector(Collector):
    def __init__(self, snapshot: Callable[[], Snapshot]) -> None:
        self._snapshot = snapshot

    def collect(self) -> Iterable[Any]:
        snap = self._snapshot()
        sensors = snap.sensors
        frames = CounterMetricFamily(
            "roompose_frames", "Frames received from the sensor", labels=["sensor"]
        )
        drops = CounterMetricFamily(
            "roompose_frames_dropped", "Frames dropped by the ring buffer (localizer behind)",
            labels=["sensor"],
        )
        reconnects = CounterMetricFamily(
            "roompose_sensor_reconnects", "Sensor reconnections", labels=["sensor"]
        )
        connected = GaugeMetricFamily(
            "roompose_sensor_connected", "1 while the sensor session is up", labels=["sensor"]
        )
        odom_ok = CounterMetricFamily(
            "roompose_odometry_accepted", "Odometry samples accepted", labels=["sensor"]
        )
        odom_bad = CounterMetricFamily(
            "roompose_odometry_rejected", "Odometry samples rejected, by reason",
            labels=["sensor", "reason"],
        )
        odom_frames = CounterMetricFamily(
            "roompose_odometry_frames", "Frames localized with odometry", labels=["sensor"]
        )
        odom_ignored = CounterMetricFamily(
            "roompose_odometry_ignored_frames",
            "Frames whose odometry the localizer ignored (it had contradicted the scan for long)",
            labels=["sensor"],
        )
        for sid, s in sensors.items():
            frames.add_metric([sid], float(s.frames))
            drops.add_metric([sid], float(s.drops))
            reconnects.add_metric([sid], float(s.reconnects))
            connected.add_metric([sid], 1.0 if s.connected else 0.0)
            odom = s.odometry
            odom_ok.add_metric([sid], float(odom.accepted if odom else 0))
            odom_frames.add_metric([sid], float(odom.frames_with_odometry if odom else 0))
            odom_ignored.add_metric([sid], float(odom.frames_odometry_ignored if odom else 0))
            for reason, n in (odom.rejected if odom else {}).items():
                odom_bad.add_metric([sid, str(reason)], float(n))
        yield from (frames, drops, reconnects, connected, odom_ok, odom_bad, odom_frames,
                    odom_ignored)
        ws = GaugeMetricFamily("roompose_ws_clients", "Open WebSocket pose streams")
        ws.add_metric([], float(snap.ws_clients))
        yield ws
        restarts = CounterMetricFamily("roompose_worker_restarts", "Worker processes restarted")
        restarts.add_metric([], float(snap.worker_restarts))
        yield restarts
        for name, st in snap.adapters.items():
            up = GaugeMetricFamily(f"roompose_{name}_connected", f"1 while the {name} adapter is up")
            up.add_metric([], 1.0 if st.connected else 0.0)
            yield up
            for key, value in st.counters.items():
                c = CounterMetricFamily(f"roompose_{name}_{key}", f"{name}: {key}")
                c.add_metric([], float(value))
                yield c


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.latency = Histogram(
            "roompose_pose_latency_seconds",
            "Telegram received to pose on the bus",
            ["sensor"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.compute = Histogram(
            "roompose_localize_seconds",
            "Localizer time per frame inside the worker",
            ["sensor"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.late = Counter(
            "roompose_frames_late",
            "Frames dropped because they waited past pipeline.frame_deadline_s",
            ["sensor"],
            registry=self.registry,
        )
        self.bridged = Counter(
            "roompose_frames_bridged",
            "Frames not published (late or dropped) but fitted with the next frame: "
            "pipeline.bridge_late_frames",
            ["sensor"],
            registry=self.registry,
        )
        self.poses = Counter(
            "roompose_poses", "Poses produced, by status", ["sensor", "status"], registry=self.registry
        )

    def attach(self, snapshot: Callable[[], Snapshot]) -> None:
        self.registry.register(_LiveCollector(snapshot))

    def render(self) -> bytes:
        return generate_latest(self.registry)
