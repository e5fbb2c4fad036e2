"""Simulated wheel odometry: the trajectory's motion seen through imperfect wheels.

Each step between two odometry ticks is the true body-frame increment of the trajectory
(vehicle = sensor here: the simulator has no mounting offset), then distorted as wheel
odometry distorts it:

- **scale error**: every translation is ``(1 + scale_error)`` times the true one (a wrong
  wheel radius);
- **heading bias**: ``heading_bias_rad_per_m`` of spurious yaw per metre driven (unequal
  wheel radii: a straight drive curves);
- **slip**: white noise on each step, ``slip_sigma_m + slip_fraction · |step|`` along and
  across the step and ``turn_sigma_rad + turn_fraction · |turn|`` on its rotation.

A tick whose trajectory velocity is zero at both ends adds no motion, even when the pose
jumps: a static trajectory's jumps are kidnaps, which wheels do not see. The readings are
cumulative poses in the odometry's own frame (starting at 0, 0, 0) plus the measured body
twist held from the reading to the next one (so that a zero-order-hold integration of the
twists gives back the poses), stamped on the sensor clock like the frames.
Pure and seeded: the same arguments give the same readings.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from roompose.core.geom import between, compose, log_se2
from roompose.core.types import NAV350_SCAN_PERIOD_S, FloatArray
from roompose.sim.trajectory import Trajectory


@dataclass(frozen=True, slots=True)
class OdometryModel:
    """Error model of wheel odometry (defaults: the issue's benchmark odometry)."""

    scale_error: float = 0.02
    heading_bias_rad_per_m: float = math.radians(0.5)
    slip_sigma_m: float = 0.0
    slip_fraction: float = 0.02
    turn_sigma_rad: float = 0.0
    turn_fraction: float = 0.03
    rate_hz: float = 50.0

    @staticmethod
    def perfect(rate_hz: float = 50.0) -> OdometryModel:
        return OdometryModel(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, rate_hz)


@dataclass(frozen=True, slots=True)
class OdometryReading:
    """One odometry tick: cumulative pose (odom frame) and measured body twist."""

    stamp_ms: int
    x_m: float
    y_m: float
    theta_rad: float
    vx_m_s: float
    vy_m_s: float
    omega_rad_s: float

    def to_json(self) -> dict[str, float | int]:
        """The REST / MQTT odometry sample (``stamp`` in ms of the sensor clock)."""
        return {
            "stamp": self.stamp_ms,
            "x": round(self.x_m, 6),
            "y": round(self.y_m, 6),
            "theta": round(self.theta_rad, 7),
            "vx": round(self.vx_m_s, 6),
            "vy": round(self.vy_m_s, 6),
            "omega": round(self.omega_rad_s, 7),
        }


def simulate_odometry(
    trajectory: Trajectory,
    duration_s: float,
    *,
    model: OdometryModel | None = None,
    seed: int = 0,
    t0: float = 0.0,
    stamp0_ms: int = 0,
) -> list[OdometryReading]:
    """Odometry ticks at ``model.rate_hz`` over ``[t0, t0 + duration_s]`` (both ends)."""
    m = model or OdometryModel()
    if m.rate_hz <= 0:
        raise ValueError("odometry rate must be positive")
    n = math.floor(duration_s * m.rate_hz + 1e-9) + 1
    t = t0 + np.arange(n, dtype=np.float64) / m.rate_hz
    truth = trajectory.pose_at(t)
    moving = np.any(np.abs(trajectory.velocity_at(t)) > 1e-12, axis=1)
    # Seeded apart from the frames' generator (seed, k) so adding odometry changes no frame.
    rng = np.random.default_rng([int(seed), 0x0D0])
    noise = rng.standard_normal((n, 3))
    dt = 1.0 / m.rate_hz
    steps = [
        _measured_step(truth[k - 1], truth[k], bool(moving[k - 1] or moving[k]), m, noise[k])
        for k in range(1, n)
    ]
    # The velocity a reading reports is the one held until the next tick (the twist whose
    # exponential is the next step): integrating the readings with a zero-order hold, as an
    # odometry buffer does, gives back their poses. The last reading repeats the last step's.
    twists = [log_se2(st) / dt for st in steps]
    twists.append(twists[-1] if twists else np.zeros(3, dtype=np.float64))
    odom = np.zeros(3, dtype=np.float64)
    out: list[OdometryReading] = []
    for k in range(n):
        if k > 0:
            odom = compose(odom, steps[k - 1])
        tw = twists[k]
        out.append(
            OdometryReading(
                stamp_ms=stamp0_ms + round(1000.0 * t[k]),
                x_m=float(odom[0]),
                y_m=float(odom[1]),
                theta_rad=float(odom[2]),
                vx_m_s=float(tw[0]),
                vy_m_s=float(tw[1]),
                omega_rad_s=float(tw[2]),
            )
        )
    return out


def _measured_step(
    a: FloatArray, b: FloatArray, moving: bool, m: OdometryModel, z: FloatArray
) -> FloatArray:
    """The body-frame increment a → b as the wheels report it."""
    if not moving:
        return np.zeros(3, dtype=np.float64)
    d = between(a, b)
    dist = math.hypot(float(d[0]), float(d[1]))
    turn = abs(float(d[2]))
    s_xy = m.slip_sigma_m + m.slip_fraction * dist
    s_th = m.turn_sigma_rad + m.turn_fraction * turn
    return np.array(
        [
            d[0] * (1.0 + m.scale_error) + s_xy * z[0],
            d[1] * (1.0 + m.scale_error) + s_xy * z[1],
            d[2] + m.heading_bias_rad_per_m * dist + s_th * z[2],
        ],
        dtype=np.float64,
    )


def readings_per_frame(
    readings: list[OdometryReading], period_s: float = NAV350_SCAN_PERIOD_S
) -> list[OdometryReading]:
    """One reading per scan period (the first at or after each period start): what a client
    forwarding at the scan rate (``mNPOSSetSpeed`` ≤ 8 Hz) would pass on."""
    out: list[OdometryReading] = []
    next_ms = float(readings[0].stamp_ms) if readings else 0.0
    step_ms = 1000.0 * period_s
    for r in readings:
        if r.stamp_ms >= next_ms:
            out.append(r)
            while next_ms <= r.stamp_ms:
                next_ms += step_ms
    return out


def held_twists(readings: list[OdometryReading]) -> list[OdometryReading]:
    """The readings with each velocity replaced by the one that, held until the next reading,
    leads exactly to that reading's pose (the mean twist of the interval; the last reading
    keeps its own). Sparse velocity ticks (``mNPOSSetSpeed`` at 8 Hz) made from single
    instantaneous velocities would miss a turn that starts between two ticks by up to
    ``omega · 0.125 s`` of heading; these do not."""
    out: list[OdometryReading] = []
    for a, b in itertools.pairwise(readings):
        dt_s = (b.stamp_ms - a.stamp_ms) / 1000.0
        if dt_s <= 0:
            out.append(a)
            continue
        rel = between(np.array([a.x_m, a.y_m, a.theta_rad]), np.array([b.x_m, b.y_m, b.theta_rad]))
        tw = log_se2(rel) / dt_s
        out.append(replace(a, vx_m_s=float(tw[0]), vy_m_s=float(tw[1]), omega_rad_s=float(tw[2])))
    out.extend(readings[len(out):])
    return out


__all__ = [
    "OdometryModel",
    "OdometryReading",
    "held_twists",
    "readings_per_frame",
    "simulate_odometry",
]
