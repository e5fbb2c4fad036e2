"""make mutate's pytest plugin: per-mutant test selection by line coverage (see scripts/mutate.py
and docs/testing.md). Copied into each scratch project as ``plugins/_mutate_order.py`` and
loaded through PYTEST_PLUGINS, not a command-line option, so that mutmut's fingerprint of the
pytest arguments, and with it the verdicts of a resumed run, stay as they are.

mutmut hands each mutant every test that reached the mutated *function*. This plugin:

- in mutmut's stats run (``MUTANT_UNDER_TEST=stats``), records with coverage.py's dynamic
  contexts which test executed which line of the mutated files (the trampolines call the
  unmutated copies, ``x_f__mutmut_orig``, then), into ``mutmut-linecov.json``. Data shared
  between tests is credited to every test that uses it, not only to the first: the
  ``functools`` caches of ``tests.helpers.*`` are cleared before each test (each test that asks
  for the cached survey computes it in its own context), and the setup of every fixture wider
  than a function gets a context of its own whose lines go to every test requesting the fixture;
- per mutant, keeps only the tests that executed the mutated *statement*: a test that never
  runs it runs the same code as with the original and cannot kill the mutant. No test left
  means pytest exits 5, which mutmut reports as "no tests". Where the statement cannot be placed
  (a signature's default, a decorator) or ran while the tests were collected (a parametrize
  list built by the code under test), mutmut's selection is kept as it is;
- runs the kept tests fastest first (durations from mutmut's stats): mutmut stops at the first
  failure, and a quick exact-value test usually gives it before a slow property test starts;
- makes hypothesis deterministic and skips its shrinking: the stats run's coverage then holds
  for every mutant run, and a failing example needs no minimising to count as a kill;
- limits every test of a mutant run to its own measured time: CPU time ``CPU_FACTOR`` × the
  test's stats-run duration + ``CPU_SECONDS`` (the kernel's ``RLIMIT_CPU``: SIGXCPU, which
  mutmut reports as "timeout"), wall time ``WALL_FACTOR`` × it + ``WALL_SECONDS`` (for a mutant
  that sleeps or waits: exit code 36, mutmut's "timeout" too). mutmut's own limit is 15 × (the
  time of *every* test reaching the mutated function + 1 s): for a function that every test
  parsing a room reaches, minutes per looping mutant. CPU time does not grow with the machine's
  load as wall time does, so the tight limit is the CPU one.
"""

from __future__ import annotations

import ast
import contextlib
import json
import os
import resource
import signal
import sys
import textwrap
from collections.abc import Generator, Iterable, Mapping
from pathlib import Path
from typing import Any

import pytest

STATS = Path("mutmut-stats.json")
LINECOV = Path("mutmut-linecov.json")
#: The pseudo-test for lines run outside any test (imports, collection).
COLLECT = ""
#: A mutant run's limit per test (see the module's docstring). The stats run measures with
#: coverage on, so its durations are on the long side already; the constants cover what a test
#: can pay in a mutant run and not in the stats run (the fixtures of a session shared with
#: other tests, pytest's collection before the first test).
CPU_FACTOR = 4.0
CPU_SECONDS = 4.0
WALL_FACTOR = 10.0
WALL_SECONDS = 30.0
#: mutmut's exit code for a timed-out mutant.
TIMEOUT_EXIT = 36

# Loaded once in mutmut's main process, so that the workers forked from it have them already.
_durations: dict[str, float] | None = None
_linecov: dict[str, Any] | None = None
_cov: Any = None
#: The coverage context now recorded into: a test's node id or a fixture's context.
_context = COLLECT
#: The prefix of a fixture's context (a node id never starts with it).
FIXTURE = "fixture "
#: The modules whose ``functools`` caches are cleared before each test of the stats run.
HELPERS = "tests.helpers"


def _load() -> None:
    global _durations, _linecov
    # Not there yet in the stats run itself: tried again at the next session.
    if _durations is None:
        with contextlib.suppress(OSError, ValueError, KeyError):
            _durations = json.loads(STATS.read_text())["duration_by_test"]
    if _linecov is None:
        with contextlib.suppress(OSError, ValueError):
            _linecov = json.loads(LINECOV.read_text())


def pytest_configure(config: Any) -> None:
    try:
        from hypothesis import Phase, settings
    except ImportError:
        return
    settings.register_profile(
        "mutate", derandomize=True, database=None,
        phases=[Phase.explicit, Phase.reuse, Phase.generate],
    )
    settings.load_profile("mutate")


# --- line coverage per test, in the stats run -------------------------------------------------

def _mutated_files() -> list[Path]:
    # mutmut writes a .spans index beside every file it mutated.
    return [p.with_suffix("") for p in Path("src").rglob("*.py.spans")]


def pytest_sessionstart(session: Any) -> None:
    global _cov
    _load()
    if os.environ.get("MUTANT_UNDER_TEST") != "stats":
        return
    import coverage

    # Greenlets too: SQLAlchemy's asyncio layer runs every statement in one, and without
    # coverage following the switches the store's lines after an ``await conn.execute(...)``
    # were recorded as run by no test (their mutants "no tests", others' selections wrong).
    concurrency = ["thread"]
    with contextlib.suppress(ImportError):
        import greenlet  # noqa: F401

        concurrency.append("greenlet")
    _cov = coverage.Coverage(data_file=None, concurrency=concurrency,
                             include=[str(p.resolve()) for p in _mutated_files()])
    _cov.start()


def clear_helper_caches(prefix: str = HELPERS) -> int:
    """Clears the caches of the functions defined in the modules ``prefix`` and ``prefix.*``
    (``functools.cache``/``lru_cache``: whatever has ``cache_clear``); the number cleared."""
    n = 0
    for name, mod in list(sys.modules.items()):
        if mod is None or not (name == prefix or name.startswith(prefix + ".")):
            continue
        for obj in list(vars(mod).values()):
            # Only the module's own functions: an imported cached function of the service is
            # the service's state, and not the tests' to reset.
            if callable(getattr(obj, "cache_clear", None)) and getattr(obj, "__module__", None) == name:
                obj.cache_clear()
                n += 1
    return n


def fixture_context(fixturedef: Any) -> str:
    return f"{FIXTURE}{fixturedef.scope} {fixturedef.baseid}::{fixturedef.argname}"


@pytest.hookimpl(hookwrapper=True)
def pytest_fixture_setup(fixturedef: Any, request: Any) -> Generator[None, Any, None]:
    global _context
    # A session/module/class fixture is set up once, inside the first test that requests it;
    # its lines get a context of their own, credited at the end to every test requesting it
    # (in a mutant run its value, made by the mutated code, reaches each of them).
    if _cov is None or fixturedef.scope == "function":
        yield
        return
    outer = _context
    _context = fixture_context(fixturedef)
    _cov.switch_context(_context)
    try:
        yield
    finally:
        # Back to the requesting test, or to the wider fixture that requested this one.
        _context = outer
        _cov.switch_context(outer)


def fixture_users(items: Iterable[Any]) -> dict[str, set[str]]:
    """Per fixture context, the node ids of the tests that request the fixture (directly or
    through other fixtures: ``item.fixturenames`` is the closure)."""
    users: dict[str, set[str]] = {}
    for it in items:
        info = getattr(it, "_fixtureinfo", None)
        if info is None:
            continue
        for name in it.fixturenames:
            # Every definition of the name: an overriding fixture may request the one it hides.
            for fd in info.name2fixturedefs.get(name, ()):
                if fd.scope != "function":
                    users.setdefault(fixture_context(fd), set()).add(it.nodeid)
    return users


def credited(contexts: Iterable[str], users: Mapping[str, set[str]]) -> set[str]:
    """The tests a line is credited to: its test contexts, and for a fixture's context the tests
    requesting that fixture. A fixture context with no known user stands for "outside any
    test" (mutmut's selection is kept for its lines) rather than for no test at all."""
    got: set[str] = set()
    for c in contexts:
        if c.startswith(FIXTURE):
            got |= users.get(c) or {COLLECT}
        else:
            got.add(c)
    return got


def pytest_sessionfinish(session: Any, exitstatus: int) -> None:
    global _cov
    if _cov is None:
        return
    _cov.stop()
    data = _cov.get_data()
    _cov = None
    users = fixture_users(getattr(session, "items", ()))
    # A stats run over new or changed tests only (mutmut's incremental stats) adds to the map.
    old: dict[str, Any] = {"tests": [], "files": {}}
    if LINECOV.exists():
        old = json.loads(LINECOV.read_text())
    tests: list[str] = old["tests"]
    index = {t: i for i, t in enumerate(tests)}
    files: dict[str, dict[str, list[int]]] = old["files"]
    for rel in _mutated_files():
        by_line = files.setdefault(str(rel), {})
        for line, contexts in data.contexts_by_lineno(str(rel.resolve())).items():
            got = set(by_line.get(str(line), ()))
            for c in credited(contexts, users):
                got.add(index.setdefault(c, len(index)))
            by_line[str(line)] = sorted(got)
    tests = sorted(index, key=index.__getitem__)
    LINECOV.write_text(json.dumps({"tests": tests, "files": files}))


# --- selection and order per mutant ------------------------------------------------------------

def mutated_lines(mutant: str) -> tuple[str, set[int]] | None:
    """The mutated file (relative to the mutants folder) and the lines, in the unmutated copy of
    the function, of the statement that the mutant changes; None where it cannot be placed."""
    module, _, generated = mutant.rpartition(".")
    orig_name = generated.partition("__mutmut_")[0] + "__mutmut_orig"
    base = Path("src", *module.split("."))
    rel = next((p for p in (base.with_suffix(".py"), base / "__init__.py")
                if Path(f"{p}.spans").exists()), None)
    if rel is None:
        return None
    spans = json.loads(Path(f"{rel}.spans").read_text())["spans"]
    if orig_name not in spans or generated not in spans:
        return None
    text = rel.read_text().splitlines()
    (o0, o1), (m0, m1) = spans[orig_name], spans[generated]
    # The two copies differ in their own name and in the mutation only.
    orig = [line.replace(orig_name, generated) for line in text[o0 - 1:o1]]
    mut = text[m0 - 1:m1]
    k = next((i for i, (a, b) in enumerate(zip(orig, mut, strict=False)) if a != b), None)
    if k is None:
        return None
    line = k + 1  # in the copy's own text, 1-based
    best: tuple[int, int] | None = None
    for node in ast.walk(ast.parse(textwrap.dedent("\n".join(orig)))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name == generated:
            continue
        if not isinstance(node, (ast.stmt, ast.excepthandler)):
            continue
        lo, hi = node.lineno, node.end_lineno or node.lineno
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.stmt):
            # A compound statement: the mutation is in its header (which may share a line
            # with the body: `if x: return y`).
            hi = max(lo, body[0].lineno - 1)
        if lo <= line <= hi and (best is None or hi - lo < best[1] - best[0]):
            best = (lo, hi)
    if best is None:
        return None  # the signature or a decorator: evaluated when the module is imported
    return str(rel), {o0 + i - 1 for i in range(best[0], best[1] + 1)}


def select(mutant: str, items: list[Any]) -> list[Any]:
    """The tests of ``items`` that executed the statement the mutant changes."""
    if _linecov is None:
        return items
    try:
        placed = mutated_lines(mutant)
    except (OSError, ValueError, SyntaxError, KeyError):
        placed = None
    if placed is None or placed[0] not in _linecov["files"]:
        return items
    rel, lines = placed
    by_line = _linecov["files"][rel]
    names = _linecov["tests"]
    reached = {names[i] for ln in lines for i in by_line.get(str(ln), ())}
    if COLLECT in reached:
        return items
    return [it for it in items if it.nodeid in reached]


def _cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _wall_expired(*_: object) -> None:
    # Not an exception: pytest would report it as the test's failure, a kill, not a timeout.
    os._exit(TIMEOUT_EXIT)


def limits(duration_s: float, used_cpu_s: float) -> tuple[int, float]:
    """The soft ``RLIMIT_CPU`` (whole seconds of the process's CPU time) and the wall seconds for
    a test that took ``duration_s`` in the stats run, ``used_cpu_s`` of CPU spent before it."""
    cpu = used_cpu_s + CPU_FACTOR * duration_s + CPU_SECONDS
    return int(cpu) + 1, WALL_FACTOR * duration_s + WALL_SECONDS


_hard_cpu: int | None = None


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: Any) -> None:
    global _hard_cpu, _context
    if _cov is not None:
        # Before the test's fixtures are set up (tryfirst): a cached helper that a fixture calls
        # is recomputed too.
        clear_helper_caches()
        _context = item.nodeid
        _cov.switch_context(_context)
    if "__mutmut_" not in os.environ.get("MUTANT_UNDER_TEST", "") or _durations is None:
        return
    d = _durations.get(item.nodeid)
    if d is None:
        return  # a test the stats run did not time: mutmut's limits alone
    soft_now, hard = resource.getrlimit(resource.RLIMIT_CPU)
    if _hard_cpu is None:
        # mutmut's own CPU limit (its soft one) stays the ceiling.
        _hard_cpu = soft_now
    cpu, wall = limits(d, _cpu_seconds())
    if _hard_cpu != resource.RLIM_INFINITY:
        cpu = min(cpu, _hard_cpu)
    resource.setrlimit(resource.RLIMIT_CPU, (cpu, hard))
    signal.signal(signal.SIGALRM, _wall_expired)
    signal.setitimer(signal.ITIMER_REAL, wall)


def pytest_runtest_logfinish(nodeid: str, location: Any) -> None:
    if _hard_cpu is not None:
        signal.setitimer(signal.ITIMER_REAL, 0)


def pytest_collection_modifyitems(session: Any, config: Any, items: list[Any]) -> None:
    mutant = os.environ.get("MUTANT_UNDER_TEST", "")
    if "__mutmut_" in mutant:
        keep = select(mutant, items)
        if len(keep) < len(items):
            kept = {id(it) for it in keep}
            config.hook.pytest_deselected(items=[it for it in items if id(it) not in kept])
            items[:] = keep
    if _durations is not None:
        dur = _durations
        items.sort(key=lambda it: dur.get(it.nodeid, float("inf")))
