"""Project-wide test fixtures. Area-specific fixtures live in tests/helpers/<area>.py."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

# The room store on each real database, for every store test (defined with the service helpers).
from tests.helpers.service import store  # noqa: F401

ROOT = Path(__file__).resolve().parents[1]
#: The project's shared folder (design card, protocol notes, real data) sits beside the repo.
SHARED = ROOT.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.fail(f"the shared folder is missing beside the repository ({SHARED.name}/)")
    return SHARED


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def port() -> int:
    return free_port()
