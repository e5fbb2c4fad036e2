"""Where a command for one sensor is carried out (pure): here, at the owner, or nowhere yet.

A command that changes a track (room, initial pose, odometry) must run on the instance that
polls the sensor. Any other instance forwards it there, once: a request that arrives already
forwarded and finds this instance not the owner is refused, so two instances whose views of
the owners disagree for a moment never pass a request back and forth.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Request header marking a forwarded command (its value: the instance that forwarded it);
#: the same header on the answer names that instance to the caller.
FORWARDED_BY = "X-Roompose-Forwarded-By"
#: Response header naming the instance that answered (a forwarded command: the owner).
INSTANCE = "X-Roompose-Instance"


@dataclass(frozen=True, slots=True)
class Local:
    """This instance owns the sensor (or there is no cluster): carry the command out here."""


@dataclass(frozen=True, slots=True)
class Forward:
    """Send the command to ``owner`` at its advertised ``url``."""

    owner: str
    url: str


@dataclass(frozen=True, slots=True)
class Refuse:
    """No instance to carry it out now (a 409 naming what is known of the owner)."""

    reason: str


Route = Local | Forward | Refuse


def route_command(
    sensor: str, *, me: str, owns: bool, owner: str | None, owner_url: str | None,
    forwarded: bool,
) -> Route:
    """The decision for a command about ``sensor`` arriving at instance ``me``.

    ``owner`` / ``owner_url``: this instance's current view of who holds the lease and where
    that instance says it listens (``None`` when it is not among the live instances).
    """
    if owns:
        return Local()
    where = f" at {owner_url}" if owner and owner_url else ""
    if forwarded:
        # One hop only: the instance that sent it here had a different view of the owner.
        return Refuse(
            f"sensor {sensor!r} is not polled by instance {me} (a command forwarded here; "
            f"this instance sees {owner or '(no owner yet)'}{where}); retry"
        )
    if owner is None or owner == me or owner_url is None:
        # No owner yet, or one whose lease this instance has just lost or whose heartbeat has
        # lapsed: the sensor is between owners for at most a lease.
        return Refuse(
            f"sensor {sensor!r} is polled by no live instance yet "
            f"(last owner {owner or '(none)'}); retry in a few seconds"
        )
    return Forward(owner, owner_url)
