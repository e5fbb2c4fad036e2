"""Motion model: predict the sensor's pose from wheel odometry, with noise that grows with motion.

The odometry increment between two scans is taken from the vehicle's cumulative odometry
poses (``odom_prev⁻¹ ⊕ odom_now``, in the vehicle frame at the previous scan), moved to the
sensor through the mount (``T_vehicle_sensor``), and composed onto the previous sensor pose.
Its noise follows the odometry model of Thrun et al. (and Nav2 AMCL's α₁–α₄): the turn's
variance grows with the turn (α₁) and the distance (α₂), the distance's with the distance
(α₃) and the turn (α₄), and the sideways slip with the distance (α₅, as AMCL's omni model);
a floor per prediction covers slip at standstill and time jitter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from roompose.core.geom import compose, compose_jacobian_left, compose_jacobian_right, inverse
from roompose.core.types import FloatArray, Pose2D


@dataclass(frozen=True, slots=True)
class MotionNoise:
    alpha1: float = 0.01  # rad² of turn noise per rad² of turn
    alpha2: float = 0.0003  # rad² of turn noise per m² of travel (about 1°/m)
    alpha3: float = 0.0025  # m² of travel noise per m² of travel (5 %)
    alpha4: float = 0.0001  # m² of travel noise per rad² of turn
    alpha5: float = 0.001  # m² of sideways slip per m² of travel (about 3 %)
    floor_xy_m: float = 0.01  # per prediction
    floor_theta_rad: float = math.radians(0.3)


def odometry_increment(odom_prev: Pose2D, odom_now: Pose2D) -> FloatArray:
    """The vehicle's motion (3,) between two cumulative odometry poses, in the earlier frame."""
    return compose(inverse(odom_prev.as_array()), odom_now.as_array())


def increment_covariance(delta_vehicle: FloatArray, noise: MotionNoise) -> FloatArray:
    """Covariance (3x3) of an odometry increment in its own (earlier vehicle) frame."""
    d = math.hypot(float(delta_vehicle[0]), float(delta_vehicle[1]))
    turn = abs(float(delta_vehicle[2]))
    var_d = noise.alpha3 * d * d + noise.alpha4 * turn * turn + noise.floor_xy_m**2
    var_t = noise.alpha1 * turn * turn + noise.alpha2 * d * d + noise.floor_theta_rad**2
    # Along the travel direction the distance error, across it the sideways slip.
    if d > 1e-9:
        ux, uy = float(delta_vehicle[0]) / d, float(delta_vehicle[1]) / d
    else:
        ux, uy = 1.0, 0.0
    side = noise.alpha5 * d * d + noise.floor_xy_m**2
    cov = np.zeros((3, 3))
    cov[0, 0] = var_d * ux * ux + side * uy * uy
    cov[1, 1] = var_d * uy * uy + side * ux * ux
    cov[0, 1] = cov[1, 0] = (var_d - side) * ux * uy
    cov[2, 2] = var_t
    return cov


def predict_from_odometry(
    T_room_sensor: FloatArray,
    cov_room_sensor: FloatArray,
    odom_prev: Pose2D,
    odom_now: Pose2D,
    T_vehicle_sensor: FloatArray,
    noise: MotionNoise,
) -> tuple[FloatArray, FloatArray]:
    """The sensor's predicted pose (3,) and covariance (3x3) after the odometry increment."""
    delta_vehicle = odometry_increment(odom_prev, odom_now)
    # Sensor-frame increment: T_sensor_vehicle ⊕ δ ⊕ T_vehicle_sensor.
    delta_sensor = compose(compose(inverse(T_vehicle_sensor), delta_vehicle), T_vehicle_sensor)
    pred = compose(T_room_sensor, delta_sensor)
    ja, jb = compose_jacobian_left(T_room_sensor, delta_sensor), compose_jacobian_right(T_room_sensor)
    q = increment_covariance(delta_vehicle, noise)
    # The mount turns the increment's frame; its lever arm on the noise is neglected (the
    # floor covers it for mounts of a metre or less).
    r = compose_jacobian_right(np.array([0.0, 0.0, -float(T_vehicle_sensor[2])]))
    q_sensor = r @ q @ r.T
    cov = ja @ cov_room_sensor @ ja.T + jb @ q_sensor @ jb.T
    return pred, 0.5 * (cov + cov.T)
