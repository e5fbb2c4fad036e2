"""``roompose sim``: recording + truth + room, byte-identical for a seed, for every scene."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from roompose.cli import main
from roompose.core.room import parse_room
from roompose.runtime.recording import read_scans
from roompose.sim import BUILTIN_SCENES


def _sim(tmp: Path, tag: str, *extra: str) -> tuple[Path, Path, Path]:
    rec, truth, room = tmp / f"{tag}.cola", tmp / f"{tag}.jsonl", tmp / f"{tag}.json"
    rc = main(["sim", *extra, "--output", str(rec), "--truth", str(truth), "--room", str(room)])
    assert rc == 0
    return rec, truth, room


def test_same_seed_gives_byte_identical_files(tmp_path: Path) -> None:
    args = ("--scene", "paper", "--trajectory", "static:12", "--frames-per-pose", "2",
            "--people", "2", "--seed", "5")
    a = _sim(tmp_path, "a", *args)
    b = _sim(tmp_path, "b", *args)
    c = _sim(tmp_path, "c", *args[:-1], "6")
    for x, y in zip(a, b, strict=True):
        assert x.read_bytes() == y.read_bytes()
    assert a[0].read_bytes() != c[0].read_bytes()
    assert a[1].read_bytes() != c[1].read_bytes()


@pytest.mark.parametrize("dialect", ["A", "B"])
def test_recording_decodes_and_matches_its_truth(tmp_path: Path, dialect: str) -> None:
    rec, truth, room = _sim(tmp_path, "d", "--scene", "paper", "--trajectory", "drive:3",
                            "--dialect", dialect, "--seed", "1")
    head = rec.read_bytes()[:8]
    assert head.startswith(b"\x02\x02\x02\x02") == (dialect == "B")
    scans = list(read_scans(rec))
    lines = [json.loads(x) for x in truth.read_text().splitlines()]
    assert len(scans) == len(lines) == 24
    assert [s.stamp_ms for s in scans] == [ln["stamp_ms"] for ln in lines]
    assert [ln["stamp_ms"] for ln in lines] == [125 * k for k in range(24)]
    for s, ln in zip(scans, lines, strict=True):
        assert s.n == 1440
        dp = s.device_pose
        assert dp is not None
        assert math.hypot(dp.x - ln["x"], dp.y - ln["y"]) < 0.05
        assert abs(math.remainder(dp.theta - ln["theta"], 2 * math.pi)) < 0.01
        moved = math.hypot(ln["end"]["x"] - ln["x"], ln["end"]["y"] - ln["y"])
        assert moved == pytest.approx(1.5 * 0.125 * 1439 / 1440, abs=0.01)  # 1.5 m/s
    assert parse_room(json.loads(room.read_text())).name == "paper"


@pytest.mark.parametrize("name", BUILTIN_SCENES)
def test_every_builtin_scene_makes_a_data_set(tmp_path: Path, name: str) -> None:
    rec, truth, room = _sim(tmp_path, name, "--scene", name, "--trajectory", "static:3")
    assert len(list(read_scans(rec))) == 3
    assert len(truth.read_text().splitlines()) == 3
    assert parse_room(json.loads(room.read_text())).name == name


def test_bad_arguments_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = str(tmp_path / "x.cola")
    assert main(["sim", "--trajectory", "wobble:3", "--output", out]) == 2
    assert "wobble" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "roompose.room/1", "name": "x", "walls": [[[0, 0], [1, 0]]]}')
    assert main(["sim", "--input-room", str(bad), "--output", out]) == 2
    assert "$.walls[0]" in capsys.readouterr().err
