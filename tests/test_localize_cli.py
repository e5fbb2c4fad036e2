"""``roompose localize`` end to end: a simulated .cola recording in, pose messages out."""

from __future__ import annotations

import gzip
import json
import math
from itertools import islice
from pathlib import Path

import pytest

from roompose.cli import main
from roompose.core.mapping import map_from_poses
from roompose.core.room import room_to_doc
from roompose.runtime.carmen import read_carmen


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("loc")
    paths = {"rec": d / "rec.cola", "truth": d / "truth.jsonl", "room": d / "room.json"}
    rc = main(["sim", "--scene", "paper", "--trajectory", "static:3", "--frames-per-pose", "3",
               "--seed", "4", "--output", str(paths["rec"]), "--truth", str(paths["truth"]),
               "--room", str(paths["room"])])
    assert rc == 0
    return paths


def _lines(p: Path) -> list[dict[str, object]]:
    return [json.loads(x) for x in p.read_text().splitlines() if x.strip()]


def test_localize_finds_every_pose_without_an_initial_pose(dataset: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "poses.jsonl"
    rc = main(["localize", "--room", str(dataset["room"]), "--input", str(dataset["rec"]),
               "--output", str(out)])
    assert rc == 0
    msgs, truth = _lines(out), _lines(dataset["truth"])
    assert len(msgs) == len(truth) == 9
    good = 0
    for seq, (m, t) in enumerate(zip(msgs, truth, strict=True)):
        assert m["seq"] == seq and m["sensor_ts_ms"] == t["stamp_ms"]
        assert str(m["stamp"]).endswith("Z") and m["room_id"] == "paper"
        assert m["status"] in ("initializing", "tracking", "relocalizing")
        assert isinstance(m["x"], float) and isinstance(m["y"], float)
        cov = m["covariance"]
        assert isinstance(cov, list) and len(cov) == 3 and cov[0][0] > 0
        assert 0.0 <= float(m["quality"]) <= 1.0  # type: ignore[arg-type]
        err = math.hypot(m["x"] - t["x"], m["y"] - t["y"])  # type: ignore[operator]
        if seq in (3, 6):
            # The vehicle jumps to the next static pose here: the frame does not fit the
            # prediction but fits the room elsewhere, so it is relocalized on that frame, with
            # the reason, and not reported as `tracking` until the next frame confirms it.
            assert m["status"] == "relocalizing" and m.get("reason")
            assert err < 0.01
        elif m["status"] == "tracking" or seq == 0:
            assert err < 0.01
            good += 1
    assert good == 7 and msgs[-1]["status"] == "tracking"


def test_localize_with_initial_pose_to_stdout(dataset: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    """Seeded with the first true pose, every frame where the vehicle did not just jump to the
    next static pose matches the simulator's ground truth (truth.jsonl, not the localizer)."""
    truth = _lines(dataset["truth"])
    t = truth[0]
    rc = main(["localize", "--room", str(dataset["room"]), "--input", str(dataset["rec"]),
               "--initial", f"{t['x']},{t['y']},{t['theta']}"])
    assert rc == 0
    msgs = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(msgs) == 9 and msgs[1]["status"] == "tracking"
    # Frames 3 and 6 are the jumps between the 3 static poses (3 frames each).
    for seq in (0, 1, 2, 4, 5, 7, 8):
        m, tr = msgs[seq], truth[seq]
        assert m["sensor_ts_ms"] == tr["stamp_ms"]
        # Measured: 0.29-1.18 mm and at most 0.011 deg over these frames.
        err = math.hypot(m["x"] - tr["x"], m["y"] - tr["y"])
        dth = abs(math.remainder(m["theta"] - tr["theta"], 2 * math.pi))
        assert err < 0.003 and dth < math.radians(0.05), (seq, err, dth)


@pytest.mark.parametrize("args, why", [
    (["--room", "missing.json"], "room"),
    (["--initial", "1,2"], "initial"),
    (["--input", "garbage.cola"], "input"),
])
def test_bad_input_exits_2(dataset: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str],
                           args: list[str], why: str) -> None:
    (tmp_path / "garbage.cola").write_bytes(b"\x00\x01not a recording" * 10)
    base = {"--room": str(dataset["room"]), "--input": str(dataset["rec"])}
    extra: list[str] = []
    for k, v in zip(args[0::2], args[1::2], strict=True):
        if k in base:
            base[k] = str(tmp_path / v)
        else:
            extra += [k, v]
    argv = ["localize", *[x for kv in base.items() for x in kv], *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("roompose localize:") and len(err.strip().splitlines()) == 1


def test_localize_reads_a_carmen_log(shared_dir: Path, tmp_path: Path) -> None:
    """A map from the even scans of the real log's first 80, localization of 12 odd scans it was
    not built from, against the log's corrected poses (an external SLAM's, not ours)."""
    src = shared_dir / "data" / "carmen" / "fhw-corrected.log.gz"
    items = list(islice(read_carmen(src), 80))
    room = map_from_poses([s for s, _ in items[0::2]], [p for _, p in items[0::2]], "fhw")
    (tmp_path / "fhw.json").write_text(json.dumps(room_to_doc(room)))
    lines = []
    with gzip.open(src, "rt") as f:
        for line in f:
            if line.startswith("FLASER"):
                lines.append(line)
                if len(lines) == 24:
                    break
    log = tmp_path / "excerpt.log.gz"
    with gzip.open(log, "wt") as f:
        f.writelines(lines[1::2])
    held_out = [p for _, p in items[1:24:2]]
    p0 = held_out[0]
    out = tmp_path / "fhw.jsonl"
    rc = main(["localize", "--room", str(tmp_path / "fhw.json"), "--input", str(log),
               "--output", str(out), "--initial", f"{p0.x},{p0.y},{p0.theta}"])
    assert rc == 0
    msgs = _lines(out)
    assert len(msgs) == 12
    # Frames the localizer accepted (tracking, no `reason`: the field is optional). Measured: 10 of 12
    # (frame 0 initializes, frame 6 is rejected and carried), errors 4.2-85 mm, median 29 mm —
    # the corrected poses themselves are good to a few centimetres.
    errs = [math.hypot(m["x"] - p.x, m["y"] - p.y)  # type: ignore[operator]
            for m, p in zip(msgs, held_out, strict=True)
            if m["status"] == "tracking" and "reason" not in m]
    assert len(errs) >= 10, [(m["status"], m.get("reason")) for m in msgs]  # optional field
    assert max(errs) < 0.15 and sorted(errs)[len(errs) // 2] < 0.045, errs
