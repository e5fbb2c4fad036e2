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
twist over the step that ends at the reading, stamped on the sensor clock like the frames.
Pure and seeded: the same arguments give the same readings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from roompose.core.se2 import between, compose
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
    odom = np.zeros(3, dtype=np.float64)
    out = [OdometryReading(stamp0_ms + round(1000.0 * t[0]), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)]
    for k in range(1, n):
        step = _measured_step(truth[k - 1], truth[k], moving[k - 1] or moving[k], m, noise[k])
        odom = compose(odom, step)
        out.append(
            OdometryReading(
                stamp_ms=stamp0_ms + round(1000.0 * t[k]),
                x_m=float(odom[0]),
                y_m=float(odom[1]),
                theta_rad=float(odom[2]),
                vx_m_s=float(step[0]) / dt,
                vy_m_s=float(step[1]) / dt,
                omega_rad_s=float(step[2]) / dt,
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


__all__ = ["OdometryModel", "OdometryReading", "readings_per_frame", "simulate_odometry"]
