"""Surveys: record a sensor's frames, build the reference room, store it."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Path, Query
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from roompose.api import auth
from roompose.api.deps import service
from roompose.api.schemas import ErrorOut, SurveyIn, SurveyOut, SurveyState
from roompose.runtime.service import Service
from roompose.runtime.surveys import SurveyManager

router = APIRouter(tags=["surveys"], dependencies=[auth.viewer])
Svc = Annotated[Service, Depends(service)]
SurveyId = Annotated[str, Path(min_length=1, max_length=64, description="Survey id")]
_409: dict[int | str, dict[str, Any]] = {409: {"model": ErrorOut, "description": "Not allowed in the survey's state"}}
_404: dict[int | str, dict[str, Any]] = {404: {"model": ErrorOut, "description": "Unknown survey"}}


class SurveyCoverageOut(BaseModel):
    survey: str
    sensor: str
    state: SurveyState
    room_id: str | None = Field(
        description="The room (`ID@VERSION`) whose frame `drive` is in: the sensor's active room "
        "while recording (null when it localizes in none), the built room once `done`"
    )
    drive: list[tuple[float, float]] = Field(
        description="Where the vehicle drove, metres: while recording its poses every 0.1 m, "
        "once built the aligned pose of every usable frame; at most 2000 points, evenly "
        "decimated. Kept in memory for 10 minutes after the survey ends: empty for a "
        "survey only the store still knows"
    )
    result: str | None = Field(description="The built room (`ID@VERSION`) once `done`")


def _mgr(svc: Service) -> SurveyManager:
    if svc.surveys is None:
        raise HTTPException(503, "the service is starting")
    return svc.surveys


@router.post(
    "/surveys",
    status_code=201,
    response_model=SurveyOut,
    summary="Start recording a sensor's frames for a new reference room",
    dependencies=[auth.operator],
    responses={404: {"model": ErrorOut, "description": "Unknown sensor"}, **_409},
)
async def start_survey(body: SurveyIn, svc: Svc) -> JSONResponse:
    return JSONResponse(await _mgr(svc).start(body.sensor, body.name), status_code=201)


@router.get(
    "/surveys",
    response_model=list[SurveyOut],
    summary="Surveys, newest first (e.g. `?state=recording` to find one started elsewhere)",
)
async def list_surveys(
    svc: Svc,
    sensor: Annotated[str | None, Query(max_length=64, description="Only this sensor's")] = None,
    state: Annotated[
        list[SurveyState] | None, Query(description="Only in these states (repeatable)")
    ] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> list[dict[str, Any]]:
    return await _mgr(svc).list(sensor=sensor, states=tuple(state or ()), limit=limit)


@router.get("/surveys/{survey_id}", response_model=SurveyOut, responses=_404)
async def get_survey(survey_id: SurveyId, svc: Svc) -> dict[str, Any]:
    return await _mgr(svc).get(survey_id)


@router.get(
    "/surveys/{survey_id}/coverage",
    response_model=SurveyCoverageOut,
    summary="Where the survey drove (for the map); what it saw is the built room's `points`",
    responses=_404,
)
async def survey_coverage(survey_id: SurveyId, svc: Svc) -> dict[str, Any]:
    return await _mgr(svc).coverage(survey_id)


@router.post(
    "/surveys/{survey_id}/finish",
    status_code=202,
    response_model=SurveyOut,
    summary="Stop recording and build the room (state `building`, then `done` with `room_id`)",
    dependencies=[auth.operator],
    responses={**_404, **_409},
)
async def finish_survey(survey_id: SurveyId, svc: Svc) -> JSONResponse:
    return JSONResponse(await _mgr(svc).finish(survey_id), status_code=202)


@router.post(
    "/surveys/{survey_id}/cancel",
    response_model=SurveyOut,
    summary="Cancel a recording or building survey; nothing is stored",
    dependencies=[auth.operator],
    responses={**_404, **_409},
)
async def cancel_survey(survey_id: SurveyId, svc: Svc) -> dict[str, Any]:
    return await _mgr(svc).cancel(survey_id)
