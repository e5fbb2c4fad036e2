"""`make mutate`'s per-mutant test selection (scripts/mutate_plugin.py): the stats run's line map
credits data shared between tests (a cached helper, a session fixture) to every test using it."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
import types
from pathlib import Path

import pytest
from tests.helpers.modules import load_file

PLUGIN = Path(__file__).resolve().parents[1] / "scripts" / "mutate_plugin.py"


def _plugin() -> types.ModuleType:
    # scripts/ is no package: loaded by path (mutate.py copies it into the scratch project).
    return load_file(PLUGIN, "mutate_plugin_under_test")


# A scratch project as mutmut's stats run sees it: the mutated code under src/ (with the .spans
# index that marks a file as mutated), a cached helper under tests.helpers, a session fixture.
_CODE = """\
def shared():
    return 41 + 1


def fixture_value():
    return 7
"""
_HELPER = """\
from functools import cache

import code_under_test


@cache
def data():
    return code_under_test.shared()
"""
_TESTS = """\
import pytest

import code_under_test
from tests.helpers import shared as H


@pytest.fixture(scope="session")
def big():
    return code_under_test.fixture_value()


def test_cache_first():
    assert H.data() == 42


def test_cache_second():
    assert H.data() == 42


def test_fixture_first(big):
    assert big == 7


def test_fixture_second(big):
    assert big == 7


def test_neither():
    pass
"""


def _line(src: str, text: str) -> str:
    return str(next(i for i, ln in enumerate(src.splitlines(), 1) if text in ln))


def test_stats_run_credits_shared_data_to_every_user(tmp_path: Path) -> None:
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "code_under_test.py").write_text(_CODE)
    (tmp_path / "src" / "code_under_test.py.spans").write_text('{"spans": {}}')
    helpers = tmp_path / "tests" / "helpers"
    helpers.mkdir(parents=True)
    (tmp_path / "tests" / "__init__.py").write_text("")
    (helpers / "__init__.py").write_text("")
    (helpers / "shared.py").write_text(_HELPER)
    (tmp_path / "tests" / "test_shared.py").write_text(_TESTS)
    (tmp_path / "pytest.ini").write_text("[pytest]\n")
    env = {**os.environ, "MUTANT_UNDER_TEST": "stats",
           "PYTHONPATH": os.pathsep.join([str(tmp_path), str(tmp_path / "src"), str(PLUGIN.parent)])}
    env.pop("PYTEST_PLUGINS", None)
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "mutate_plugin", "-p", "no:cacheprovider",
         "-p", "no:randomly", "tests"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    linecov = json.loads((tmp_path / "mutmut-linecov.json").read_text())
    names = linecov["tests"]
    by_line = linecov["files"][str(Path("src", "code_under_test.py"))]

    def tests_of(line: str) -> set[str]:
        return {names[i].rpartition("::")[2] for i in by_line[line]}

    # Before the fix the cached line went to test_cache_first only and the fixture's to
    # test_fixture_first only: a mutant there never ran the second test of each pair.
    assert tests_of(_line(_CODE, "41 + 1")) == {"test_cache_first", "test_cache_second"}
    assert tests_of(_line(_CODE, "return 7")) == {"test_fixture_first", "test_fixture_second"}
    # No fixture context is left in the map as if it were a test.
    assert not [n for n in names if n.startswith("fixture ")]


def test_a_fixture_without_known_users_keeps_mutmuts_selection() -> None:
    p = _plugin()
    ctx = "fixture session ::orphan"
    users = {"fixture module tests/test_x.py::db": {"tests/test_x.py::test_a"}}
    # Unknown users: "outside any test" (COLLECT), for which select keeps every test, rather
    # than no test at all, which would turn the line's mutants into "no tests".
    assert p.credited([ctx, "tests/test_y.py::test_b"], users) == {p.COLLECT, "tests/test_y.py::test_b"}
    assert p.credited(["fixture module tests/test_x.py::db"], users) == {"tests/test_x.py::test_a"}


def test_only_the_helpers_own_caches_are_cleared(monkeypatch: pytest.MonkeyPatch) -> None:
    p = _plugin()
    calls: list[str] = []

    def own() -> int:
        calls.append("own")
        return 1

    def imported() -> int:
        calls.append("imported")
        return 2

    # A prefix of its own: clearing this session's real helpers would redo the survey.
    prefix = "fakehelpers"
    own.__module__ = f"{prefix}.cached"
    imported.__module__ = "roompose.fake_service"
    cached_own, cached_imported = functools.cache(own), functools.cache(imported)
    mod = types.ModuleType(f"{prefix}.cached")
    mod.own = cached_own  # type: ignore[attr-defined]
    mod.imported = cached_imported  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    cached_own(), cached_imported()
    calls.clear()
    assert p.clear_helper_caches(prefix) == 1
    cached_own(), cached_imported()
    assert calls == ["own"]
