"""``roompose survey`` end to end on a real ``.cola`` recording, and its bad-input exits."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from tests.helpers import paper as H

from roompose.cli import main
from roompose.commands.sim import write_dataset
from roompose.core.room import parse_room
from roompose.sim import DriveTrajectory, SensorModel, StaticTrajectory, builtin_room


@pytest.fixture(scope="module")
def drive_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    room = builtin_room("paper")
    traj = DriveTrajectory.through_room(room, speed=1.0, yaw_rate=0.8, duration=25.0, seed=5)
    out = tmp_path_factory.mktemp("survey") / "drive.cola"
    write_dataset(room, traj, SensorModel(), seed=6, people=0, dialect="B", output=out,
                  truth=None, room_out=None, n_frames=200)
    return out


def test_survey_writes_a_room_in_the_standard_orientation(drive_recording: Path, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "hall.json"
    rc = main(["survey", "--input", str(drive_recording), "--output", str(out), "--name", "hall-a"])
    assert rc == 0
    doc = json.loads(out.read_text())
    room = parse_room(doc)
    assert room.name == "hall-a" and room.meta["source"] == "survey"
    assert room.meta["frames"] == 200
    assert room.corner_model is not None
    rms, fit = H.rms_to_truth(room.points[:, :2], H.paper_room())
    assert rms < 0.015
    assert np.hypot(fit[0], fit[1]) < 0.03  # marker found: the true frame, not a rotated one
    err = capsys.readouterr().err
    assert "survey:" in err and "wrote" in err


def _assert_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str], needle: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err


def test_missing_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _assert_exit_2(["survey", "--input", str(tmp_path / "nope.cola"), "--output",
                    str(tmp_path / "r.json")], capsys, "does not exist")


def test_input_without_frames(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    junk = tmp_path / "junk.cola"
    junk.write_bytes(b"this is not a CoLa recording at all\n" * 10)
    _assert_exit_2(["survey", "--input", str(junk), "--output", str(tmp_path / "r.json"), "--quiet"],
                   capsys, "roompose survey:")
    assert not (tmp_path / "r.json").exists()


def test_recording_with_no_usable_frames(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # A sensor that sees nothing (every return beyond its range): frames, but none usable.
    room = builtin_room("paper")
    rec = tmp_path / "blind.cola"
    write_dataset(room, StaticTrajectory(np.array([[0.0, 0.0, 0.0]]), 12), SensorModel(max_range=1.0),
                  seed=1, people=0, dialect="A", output=rec, truth=None, room_out=None, n_frames=12)
    _assert_exit_2(["survey", "--input", str(rec), "--output", str(tmp_path / "r.json"), "--quiet"],
                   capsys, "no usable frames")
