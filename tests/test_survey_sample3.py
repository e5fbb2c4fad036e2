"""The survey (``core.survey``) on small hand-built inputs: the cases the survivors of the
issue-18 mutation sample (seed 460557) showed no test made — the far wall's refined line,
the residual the room's meta reports, the CLI's entry point building the service's room."""

from __future__ import annotations

import numpy as np
import pytest
from tests.helpers.localize import box_hall, make_scan

from roompose.core.room import room_to_doc
from roompose.core.survey.pipeline import build_reference_room, survey
from roompose.core.survey.standard import extremes
from roompose.core.types import Scan

#: Six poses in the box hall (10 m x 7 m with a 1 m x 0.5 m box), seen 2 s apart.
HALL_POSES = np.array([[3.0, 2.0, 0.3], [4.0, 3.0, -0.2], [6.5, 2.5, 1.0], [2.5, 5.0, 2.0],
                       [8.0, 5.5, -1.5], [5.0, 1.5, 0.7]])


@pytest.fixture(scope="module")
def hall_scans() -> list[Scan]:
    return [make_scan(box_hall(), p, np.random.default_rng(k), sigma=0.005, stamp_ms=2000 * k)
            for k, p in enumerate(HALL_POSES)]


def test_extremes_refines_the_far_wall_on_its_own_returns() -> None:
    """``extremes`` refines each outer wall on the returns within 3 cm of its own histogram
    bin. The near wall (1000 returns at 0) and the far wall seen from afar (150 at 5.01 m),
    with a row of boxes 2 and 4 cm in front of the far wall (90 returns each, too few to be a
    wall) and stuff 2.5 cm in front of the near one: the wall lines are 0 and 5.01 m exactly.
    Catches the far wall refined around the bin *inside* it: the boxes pull it 2 cm into the
    room, so the standard frame's centre is 1 cm off and every wall of the reference room is
    shifted."""
    vals = np.concatenate([np.zeros(1000), np.full(90, 0.025),  # near wall, stuff in front
                           np.full(90, 4.97), np.full(90, 4.99), np.full(150, 5.01)])  # boxes, far wall
    assert extremes(vals) == (0.0, 5.01)


def test_meta_reports_the_residual_to_a_hundredth_of_a_millimetre(hall_scans: list[Scan]) -> None:
    """The room's ``meta.rms_residual_m`` is the last re-alignment pass's RMS residual in
    metres, rounded to 5 decimals. Six frames of the box hall with 5 mm range noise and their
    poses given, one pass: about 4 mm. Catches the residual rounded to whole metres (0 for
    every survey): the operator cannot tell a survey that fits from one that does not."""
    res = survey(hall_scans, "hall", poses=HALL_POSES, passes=1, train=False)
    rms = res.room.meta["rms_residual_m"]
    assert rms == round(res.rms, 5)
    assert 0.003 < rms < 0.005


def test_build_reference_room_builds_the_services_room(hall_scans: list[Scan]) -> None:
    """``roompose survey`` (the CLI) builds its room with ``build_reference_room``'s defaults,
    the service with ``survey``'s: from the same recording both give the same room document,
    the corner classifier (seeded) included. Catches a different default seed in
    ``build_reference_room``: the CLI's room has another corner model than the service's, and
    a room rebuilt from a recording is not the one the operator surveyed."""
    cli = build_reference_room(hall_scans, "hall", poses=HALL_POSES, passes=1)
    service = survey(hall_scans, "hall", poses=HALL_POSES, passes=1).room
    assert cli.corner_model is not None  # the classifier was trained: the seed matters
    assert room_to_doc(cli) == room_to_doc(service)
