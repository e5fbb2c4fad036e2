"""What flows out of the localizer to every output: the typed pose message and its bus.

Below the runtime and above the core: it imports only :mod:`roompose.core` (and pydantic for
the schema annotations), so every adapter (HTTP, MQTT, a future ROS 2 bridge) shares one type.
"""

from roompose.poses.bus import PoseBus, Subscription
from roompose.poses.mailbox import Mailbox, MailboxClosed
from roompose.poses.message import DeviceOut, PoseMessage, pose_message
from roompose.poses.status import OdometryStatus, SensorStatus
from roompose.poses.timefmt import iso_utc

__all__ = [
    "DeviceOut",
    "Mailbox",
    "MailboxClosed",
    "OdometryStatus",
    "PoseBus",
    "PoseMessage",
    "SensorStatus",
    "Subscription",
    "iso_utc",
    "pose_message",
]
