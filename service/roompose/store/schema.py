"""The versioned SQL schema of the room store (same tables on SQLite and PostgreSQL).

``SCHEMA_VERSION`` is written into ``roompose_meta`` on creation; a database written by a newer
roompose is refused instead of being silently misread.
"""

from __future__ import annotations

from sqlalchemy import (
    JSON,
    Column,
    DateTime,
    Float,
    ForeignKeyConstraint,
    Integer,
    MetaData,
    String,
    Table,
    Text,
)

SCHEMA_VERSION = 1

metadata = MetaData()

meta = Table(
    "roompose_meta",
    metadata,
    Column("key", String(64), primary_key=True),
    Column("value", String(256), nullable=False),
)

rooms = Table(
    "rooms",
    metadata,
    Column("id", String(128), primary_key=True),
    Column("name", String(256), nullable=False),
    Column("version", Integer, nullable=False),
    Column("created", DateTime(timezone=True), nullable=False),
    Column("updated", DateTime(timezone=True), nullable=False),
)

room_versions = Table(
    "room_versions",
    metadata,
    Column("room_id", String(128), primary_key=True),
    Column("version", Integer, primary_key=True),
    Column("document", JSON, nullable=False),
    Column("checksum", String(64), nullable=False),
    Column("source", String(32), nullable=False),
    Column("created", DateTime(timezone=True), nullable=False),
    ForeignKeyConstraint(["room_id"], ["rooms.id"], ondelete="CASCADE"),
)

surveys = Table(
    "surveys",
    metadata,
    Column("id", String(64), primary_key=True),
    Column("sensor", String(64), nullable=False),
    Column("name", String(256), nullable=False),
    Column("state", String(16), nullable=False),
    Column("frames", Integer, nullable=False, default=0),
    Column("coverage", Float, nullable=False, default=0.0),
    Column("progress", Float, nullable=False, default=0.0),
    Column("room_id", String(160), nullable=True),
    Column("error", Text, nullable=True),
    Column("created", DateTime(timezone=True), nullable=False),
    Column("updated", DateTime(timezone=True), nullable=False),
)

sensor_state = Table(
    "sensor_state",
    metadata,
    Column("sensor", String(64), primary_key=True),
    Column("room_id", String(128), nullable=True),
    Column("room_version", Integer, nullable=True),
    Column("pose_x", Float, nullable=True),
    Column("pose_y", Float, nullable=True),
    Column("pose_theta", Float, nullable=True),
    Column("pose_room", String(160), nullable=True),
    Column("pose_stamp", DateTime(timezone=True), nullable=True),
    Column("updated", DateTime(timezone=True), nullable=False),
)
