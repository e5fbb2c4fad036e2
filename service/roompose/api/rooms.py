"""Rooms: upload (validated ``roompose.room/1`` JSON), list, get, delete (409 while active)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Path, Query, Request
from fastapi.responses import JSONResponse

from roompose.api import auth
from roompose.api.deps import service
from roompose.api.schemas import ErrorOut, RoomInfo, RoomOut
from roompose.core.roomjson import decode_room_json
from roompose.core.roomschema import room_json_schema
from roompose.errors import InputError
from roompose.poses import iso_utc
from roompose.runtime.service import Service
from roompose.store import StoredRoom, split_room_ref

router = APIRouter(tags=["rooms"], dependencies=[auth.viewer])
Svc = Annotated[Service, Depends(service)]
RoomId = Annotated[
    str,
    Path(
        min_length=1,
        max_length=140,
        description="Room id, or `ID@VERSION` (as surveys, `active_room` and VDA 5050 `mapId` "
        "name rooms) for one version",
    ),
]
Version = Annotated[
    int | None, Query(ge=1, le=2**31 - 1, description="Version; default: latest (or `@VERSION`)")
]

def _room_doc_schema() -> dict[str, Any]:
    """The published room schema (openapi/room.schema.json) with its ``$defs`` inlined: the
    request body schema lives inside the OpenAPI document, where ``#/$defs`` does not resolve."""
    schema = room_json_schema()
    defs = schema.pop("$defs")
    for key in ("$schema", "$id"):
        schema.pop(key)

    def inline(node: Any) -> Any:
        if isinstance(node, dict):
            ref = node.get("$ref")
            if isinstance(ref, str) and ref.startswith("#/$defs/"):
                return inline(defs[ref.removeprefix("#/$defs/")])
            return {k: inline(v) for k, v in node.items()}
        if isinstance(node, list):
            return [inline(v) for v in node]
        return node

    out: dict[str, Any] = inline(schema)
    return out


ROOM_DOC_SCHEMA: dict[str, Any] = _room_doc_schema()


# The flood limits live beside the validator so downloadMap (VDA 5050) decodes the same way.
decode_room_body = decode_room_json


def _active_for(svc: Service, room_id: str) -> list[str]:
    return sorted(
        p.id for p in svc.pipelines.values() if p.room is not None and p.room.room_id == room_id
    )


def _room_ref(room_id: str, version: int | None) -> tuple[str, int | None]:
    """``hall-a`` / ``hall-a@3`` in the path, optionally ``?version=``; both must agree."""
    rid, ref_version = split_room_ref(room_id)
    if ref_version is not None and version is not None and ref_version != version:
        raise InputError(f"{room_id!r} and version={version} name different versions")
    return rid, ref_version if ref_version is not None else version


def _info(svc: Service, r: StoredRoom) -> dict[str, Any]:
    return {
        "id": r.id,
        "ref": r.ref,
        "name": r.name,
        "version": r.version,
        "checksum": r.checksum,
        "created": iso_utc(r.created, precision="us"),
        "source": r.source,
        "active_for": _active_for(svc, r.id),
    }


@router.post(
    "/rooms",
    status_code=201,
    response_model=RoomInfo,
    summary="Upload a room document (stored as the next version of the room named by it)",
    dependencies=[auth.operator],
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": ROOM_DOC_SCHEMA}},
        }
    },
    responses={
        413: {"model": ErrorOut, "description": "Larger than `http.max_upload_bytes`"},
        422: {"model": ErrorOut, "description": "Invalid document; `path` names the value"},
    },
)
async def upload_room(request: Request, svc: Svc) -> JSONResponse:
    doc = decode_room_body(await request.body())
    stored = await svc.store.put_room(doc, source="upload")
    return JSONResponse(_info(svc, stored), status_code=201)


@router.get("/rooms", response_model=list[RoomInfo], summary="Stored rooms (latest versions)")
async def list_rooms(svc: Svc) -> list[dict[str, Any]]:
    return [_info(svc, r) for r in await svc.store.list_rooms()]


@router.get(
    "/rooms/{room_id}",
    response_model=RoomOut,
    summary="A stored room with its document",
    responses={404: {"model": ErrorOut, "description": "Unknown room or version"}},
)
async def get_room(room_id: RoomId, svc: Svc, version: Version = None) -> dict[str, Any]:
    info, doc = await svc.store.get_room(*_room_ref(room_id, version))
    return {**_info(svc, info), "document": doc}


@router.get(
    "/rooms/{room_id}/document",
    summary="The plain `roompose.room/1` document (for `roompose localize --room`, editors)",
    responses={
        200: {"content": {"application/json": {"schema": ROOM_DOC_SCHEMA}}},
        404: {"model": ErrorOut, "description": "Unknown room or version"},
    },
)
async def get_room_document(room_id: RoomId, svc: Svc, version: Version = None) -> JSONResponse:
    info, doc = await svc.store.get_room(*_room_ref(room_id, version))
    filename = f"{info.id}@{info.version}.json"
    return JSONResponse(doc, headers={"Content-Disposition": f'attachment; filename="{filename}"'})


@router.delete(
    "/rooms/{room_id}",
    status_code=204,
    summary="Delete a room and all its versions (`ID@VERSION` or `?version=`: only that one)",
    dependencies=[auth.operator],
    responses={
        404: {"model": ErrorOut, "description": "Unknown room"},
        409: {"model": ErrorOut, "description": "The room is active for a sensor"},
    },
)
async def delete_room(room_id: RoomId, svc: Svc, version: Version = None) -> None:
    rid, ver = _room_ref(room_id, version)
    if ver is None:
        await svc.store.delete_room(rid)
        return
    await svc.store.delete_room_version(rid, ver)
