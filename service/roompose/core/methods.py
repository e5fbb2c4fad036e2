"""The localizer interface and the registry of methods ``--method`` can name.

Every method is a stateful per-sensor object with the same two calls, so the CLI, the worker
pool and the benchmarks treat the paper's baselines and the default localizer alike.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from roompose.core.room import Room
from roompose.core.types import Pose2D, PoseEstimate, Scan

METHODS = ("default", "bruteforce", "montecarlo", "sgd")


class FrameLocalizer(Protocol):
    def update(self, scan: Scan, odom: Pose2D | None = None) -> PoseEstimate:
        """Localize one frame; never raises for bad data (reports a status instead).

        ``odom``: the vehicle's cumulative odometry pose at ``scan.stamp_ms`` when odometry is
        available (``roompose.core.odometry.OdometryBuffer.pose_at``); methods that cannot use
        it ignore it.
        """
        ...

    def set_initial_pose(
        self, x: float, y: float, theta: float, sigma_xy: float = 0.25, sigma_theta: float = 0.1
    ) -> None:
        """Seed tracking from an operator's / controller's pose."""
        ...

    def reset(self) -> None:
        """Forget the track (the next frame relocalizes globally)."""
        ...


def method_factory(method: str = "default") -> Callable[..., FrameLocalizer]:
    """The constructor of ``method`` (``factory(room, **options)``). Imports the method's
    modules, so each method's cost is paid on use, or once at a worker's start."""
    if method == "default":
        from roompose.core.localizer import Localizer

        return Localizer
    if method in ("bruteforce", "montecarlo", "sgd"):
        from roompose.core.paper_localizer import PaperLocalizer

        def factory(room: Room, **kw: Any) -> FrameLocalizer:
            return PaperLocalizer(room, method=method, **kw)

        return factory
    raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")


def make_localizer(room: Room, method: str = "default", **options: Any) -> FrameLocalizer:
    """Build a localizer for ``room``.

    ``options`` are the method's own: for ``default`` the flat names or group blocks of
    ``roompose.core.localizer_options.LocalizerOptions`` (unknown names raise ``ConfigError``),
    or ``options=LocalizerOptions(...)``.
    """
    loc: FrameLocalizer = method_factory(method)(room, **options)
    return loc
