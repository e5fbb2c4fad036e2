"""Process checks shared by the tests that kill, stop or orphan child processes."""

from __future__ import annotations

from pathlib import Path


def process_alive(pid: int) -> bool:
    """Whether ``pid`` is a live process: a killed child stays a zombie until reaped, and
    /proc tells a zombie from a live process (a missing entry: gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"
