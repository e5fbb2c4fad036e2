"""The room store (SQLAlchemy 2 async; SQLite by default, PostgreSQL for a fleet)."""

from roompose.store.db import (
    RoomStore,
    SensorRecord,
    StoredRoom,
    StoreError,
    SurveyRecord,
    canonical_checksum,
    room_slug,
    split_room_ref,
)

__all__ = [
    "RoomStore",
    "SensorRecord",
    "StoreError",
    "StoredRoom",
    "SurveyRecord",
    "canonical_checksum",
    "room_slug",
    "split_room_ref",
]
