"""The pure scene simulator: rooms, ray casting, the NAV-350 measurement model, people,
trajectories and ground truth. No asyncio, sockets, files or settings in here; the emulator
(``roompose.runtime.emulator``) serves these frames on TCP.
"""

from roompose.sim.frames import FrameSimulator, SimFrame, simulate_frames
from roompose.sim.geometry import REFLECTOR_RADIUS, Scene
from roompose.sim.odometry import (
    OdometryModel,
    OdometryReading,
    held_twists,
    readings_per_frame,
    simulate_odometry,
)
from roompose.sim.people import People
from roompose.sim.raycast import RayHits, cast, cast_circles, cast_segments
from roompose.sim.scenes import BUILTIN_SCENES, builtin_doc, builtin_room
from roompose.sim.sensor import (
    HIT_NONE,
    HIT_PERSON,
    HIT_REFLECTOR,
    HIT_WALL,
    SensorModel,
)
from roompose.sim.trajectory import (
    DriveTrajectory,
    StaticTrajectory,
    Trajectory,
    TwistTrajectory,
    random_static_poses,
)

__all__ = [
    "BUILTIN_SCENES",
    "HIT_NONE",
    "HIT_PERSON",
    "HIT_REFLECTOR",
    "HIT_WALL",
    "REFLECTOR_RADIUS",
    "DriveTrajectory",
    "FrameSimulator",
    "OdometryModel",
    "OdometryReading",
    "People",
    "RayHits",
    "Scene",
    "SensorModel",
    "SimFrame",
    "StaticTrajectory",
    "Trajectory",
    "TwistTrajectory",
    "builtin_doc",
    "builtin_room",
    "cast",
    "cast_circles",
    "cast_segments",
    "held_twists",
    "random_static_poses",
    "readings_per_frame",
    "simulate_frames",
    "simulate_odometry",
]
