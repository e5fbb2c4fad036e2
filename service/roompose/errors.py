"""One error hierarchy for the whole project.

Every error roompose raises on purpose derives from :class:`RoomposeError`, so callers at the
edges (CLI, HTTP, MQTT) can map them to exit codes and status codes in one place.
"""

from __future__ import annotations


class RoomposeError(Exception):
    """Base of every error roompose raises deliberately."""


class InputError(RoomposeError):
    """Bad input from a user: a file, a document, an argument. CLI exit code 2, HTTP 4xx."""


class ProtocolError(RoomposeError):
    """A telegram could not be framed or decoded."""


class FramingError(ProtocolError):
    """The byte stream is not a valid CoLa A / CoLa B frame (checksum, length, size limit)."""


class DecodeError(ProtocolError):
    """A framed telegram has the wrong tokens, counts or values for its message type."""


class DeviceError(RoomposeError):
    """The device answered with ``sFA`` or a non-zero errorCode."""

    def __init__(self, message: str, code: int | None = None) -> None:
        super().__init__(message)
        self.code = code


class FenceLost(RoomposeError):
    """This instance no longer holds the sensor's lease: the session must not send anything."""


class SensorTimeout(RoomposeError):
    """A request to the sensor got no answer in time."""


class RoomValidationError(InputError):
    """A room document is invalid; ``path`` is the JSON path of the offending value."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(f"{path}: {message}")
        self.path = path
        self.message = message


class LocalizationError(RoomposeError):
    """The numeric core could not produce a pose (reported as a status, rarely raised)."""


class SurveyError(RoomposeError):
    """A reference room could not be built from the survey frames."""


class RecordingError(InputError):
    """A recording file is unreadable or holds no usable frames."""


class ConfigError(InputError):
    """Settings are invalid."""


class NotFound(RoomposeError):
    """A stored object (room, survey, sensor) does not exist."""


class Conflict(RoomposeError):
    """The request conflicts with the current state (e.g. deleting an active room)."""


class OwnerUnreachable(RoomposeError):
    """A command forwarded to the instance polling the sensor got no answer in time (HTTP 503):
    that instance is down, frozen or cut off; its sensors move within a lease."""

    def __init__(self, message: str, owner: str, url: str) -> None:
        super().__init__(message)
        self.owner = owner
        self.url = url


class MapActionError(RoomposeError):
    """A VDA 5050 map action failed; ``error_type`` is the ``errors[].errorType`` to report
    (e.g. ``DUPLICATE_MAP``, ``UNKNOWN_MAP_ID``, ``MAP_DOWNLOAD_FAILED``)."""

    def __init__(self, error_type: str, message: str) -> None:
        super().__init__(message)
        self.error_type = error_type


class WorkerError(RoomposeError):
    """A localizer worker could not do what it was asked (the reason names the exception)."""


class WorkerGone(WorkerError):
    """The worker process died or missed its deadline; its sensors must reload their rooms."""
