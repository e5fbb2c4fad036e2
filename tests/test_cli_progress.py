"""Long commands show progress on a terminal and stay quiet when piped; `record` gives up on
a dead address instead of retrying silently for ever, and leaves no empty file."""

from __future__ import annotations

import asyncio
import os
import pty
import subprocess
import sys
from pathlib import Path

import pytest
from tests.helpers.service import emulated_sensor

from roompose.cli import main


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "roompose.cli", *args]


def _run_on_tty(cmd: list[str], timeout: float = 120.0) -> tuple[int, str]:
    """Run ``cmd`` with stderr on a pseudo-terminal; (exit code, what the terminal showed)."""
    master, slave = pty.openpty()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    return proc.wait(timeout=timeout), b"".join(chunks).decode(errors="replace")


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("progress")
    paths = {"rec": d / "rec.cola", "truth": d / "truth.jsonl", "room": d / "room.json"}
    assert main(["sim", "--scene", "paper", "--trajectory", "static:2", "--frames-per-pose", "3",
                 "--seed", "1", "--output", str(paths["rec"]), "--truth", str(paths["truth"]),
                 "--room", str(paths["room"])]) == 0
    return paths


def test_localize_progress_on_a_tty_and_silence_when_piped(recording: dict[str, Path],
                                                          tmp_path: Path) -> None:
    args = _cli("localize", "--room", str(recording["room"]), "--input", str(recording["rec"]),
                "--output", str(tmp_path / "poses.jsonl"))
    rc, shown = _run_on_tty(args)
    assert rc == 0, shown
    # Before: nothing at all for thousands of frames.
    last = shown.replace("\r\n", "\n").split("\r")[-1]
    assert "localize: 6 frames (" in last and "tracking" in last, shown
    piped = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert piped.returncode == 0 and piped.stderr == "", piped.stderr


async def test_record_progress_on_a_tty(tmp_path: Path) -> None:
    async with emulated_sensor("paper", seed=2) as emu:
        args = _cli("record", "--sensor", f"127.0.0.1:{emu.address[1]}",
                    "--output", str(tmp_path / "live.cola"), "--seconds", "1.5")
        rc, shown = await asyncio.to_thread(_run_on_tty, args)
        assert rc == 0, shown
        assert "\rrecord: " in shown and " frames (" in shown and " MB, " in shown, shown
        piped = await asyncio.to_thread(
            subprocess.run, args, capture_output=True, text=True, timeout=120
        )
    assert piped.returncode == 0
    assert "\r" not in piped.stderr and piped.stderr.startswith("recorded "), piped.stderr


def test_record_to_a_closed_port_gives_up_and_leaves_no_file(tmp_path: Path, port: int) -> None:
    out = tmp_path / "dead.cola"
    # No --seconds: before, this retried silently for ever and left an empty file.
    r = subprocess.run(_cli("record", "--sensor", f"127.0.0.1:{port}", "--output", str(out),
                            "--wait", "1"), capture_output=True, text=True, timeout=120)
    assert r.returncode == 1
    assert f"no frames received from 127.0.0.1:{port} within 1 s" in r.stderr
    assert "not written" in r.stderr
    assert not out.exists()
