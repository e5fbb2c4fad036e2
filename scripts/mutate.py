"""Mutation testing of the packages the issue-18 probe named: ``make mutate`` (not part of
``make test``). See docs/testing.md.

For each package a scratch project under ``build/mutate/<name>/`` gets a copy of ``service/`` (as
``src/``) and ``tests/`` plus a ``pyproject.toml`` whose ``[tool.mutmut]`` names the package's files and
its test files. mutmut (3.x) first runs those tests once to learn which tests reach which
function, then runs, for every mutant, only the tests that reached the mutated function
(selection by coverage). Afterwards the kill ratio per package and every surviving mutant are
printed, and a JSON summary is written to ``build/mutate/summary.json``.

The selected tests run fastest first (a small pytest plugin, ``_mutate_order``, sorts them by
the durations mutmut measured): most mutants are killed by some quick exact-value test, and
mutmut stops at the first failure. A run cut by the time cap can be continued with
``--resume`` (same scratch project, same sources and tests: only the mutants not checked yet).
After new tests are written, ``--recheck`` lays out a fresh scratch project from the working
tree and runs only the previous run's survivors and untested mutants; the other verdicts are
kept (an added test cannot un-kill a mutant). Each package's entry in ``summary.json`` is
replaced, the others' kept.

Usage: ``python scripts/mutate.py [PACKAGE ...] [--minutes N] [--jobs N] [--resume | --recheck]``
(PACKAGE: nav350, core, store, api/auth, or a single module such as core/room; default: the four
packages).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "mutate"

#: package → (files to mutate, as globs in the scratch project's src/; test files that cover them).
#: The test files are the package's own, fast, real-component tests; each mutant then runs only
#: those of them that reached the mutated function.
PACKAGES: dict[str, tuple[list[str], list[str]]] = {
    "nav350": (
        ["src/roompose/nav350/*"],
        ["tests/test_nav350_codec.py", "tests/test_nav350_framing.py", "tests/test_nav350_scan.py"],
    ),
    "store": (
        ["src/roompose/store/*"],
        ["tests/test_store.py", "tests/test_store_mapversions.py"],
    ),
    "api/auth": (
        ["src/roompose/api/auth.py"],
        ["tests/test_api_roles.py", "tests/test_api.py", "tests/test_hostile_browser.py"],
    ),
    "core": (
        ["src/roompose/core/*"],
        [
            "tests/test_core_room.py", "tests/test_fields.py", "tests/test_align_gn.py",
            "tests/test_align_correlative.py", "tests/test_geometric.py", "tests/test_corners.py",
            "tests/test_odometry_core.py", "tests/test_localizer.py", "tests/test_paper_align.py",
            "tests/test_paper_localizer.py", "tests/test_survey.py",
        ],
    ),
}

_RESULT = re.compile(r"^\s+(\S+): (.+)$")
KILLED = ("killed", "timeout", "caught by type check", "segfault")

#: Loaded through PYTEST_PLUGINS (not a command-line option, so that mutmut's cache key of the
#: pytest arguments, and with it the verdicts of a resumed run, stay as they are).
_ORDER_PLUGIN = '''"""make mutate: run the selected tests fastest first (durations measured by mutmut)."""
import json
from pathlib import Path

_DUR = None


def pytest_collection_modifyitems(session, config, items):
    global _DUR
    if _DUR is None:
        try:
            _DUR = json.loads(Path("mutmut-stats.json").read_text())["duration_by_test"]
        except (OSError, ValueError, KeyError):
            return
    items.sort(key=lambda it: _DUR.get(it.nodeid, float("inf")))
'''


def _targets(name: str) -> tuple[list[str], list[str]]:
    """Files to mutate and tests of a package, or of one module of it (``core/room``)."""
    if name in PACKAGES:
        return PACKAGES[name]
    pkg, _, mod = name.rpartition("/")
    if pkg in PACKAGES and (ROOT / "service" / "roompose" / pkg / f"{mod}.py").is_file():
        return [f"src/roompose/{pkg}/{mod}.py"], PACKAGES[pkg][1]
    raise SystemExit(f"unknown package or module {name!r}; one of {sorted(PACKAGES)} or PKG/MODULE")


def _scratch(name: str, mutate: list[str], tests: list[str], *, resume: bool = False) -> Path:
    d = BUILD / name.replace("/", "-")
    if resume:
        if not (d / "mutants").is_dir():
            raise SystemExit(f"nothing to resume in {d.relative_to(ROOT)}")
        (d / "plugins").mkdir(exist_ok=True)
        (d / "plugins" / "_mutate_order.py").write_text(_ORDER_PLUGIN)
        return d
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    # As src/roompose: mutmut names mutants by module path from ./, src/ or source/.
    shutil.copytree(ROOT / "service", d / "src",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    shutil.copytree(ROOT / "tests", d / "tests",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    # The suite finds the project's shared folder beside the repository; mutmut runs the
    # tests from <scratch>/mutants, so the folder has to sit beside that too.
    shared = ROOT.parent / "shared"
    for where in (d.parent, d):
        link = where / "shared"
        if shared.is_dir() and not link.exists():
            link.symlink_to(shared, target_is_directory=True)
    base = (ROOT / "pyproject.toml").read_text()
    cfg = {
        "source_paths": ["src"],
        "only_mutate": mutate,
        "pytest_add_cli_args_test_selection": tests,
        "pytest_add_cli_args": ["-q", "-p", "no:cacheprovider", "-W", "ignore"],
        "use_git_change_detection": False,
    }
    lines = ["", "[tool.mutmut]"]
    for k, v in cfg.items():
        lines.append(f"{k} = {json.dumps(v)}")
    (d / "pyproject.toml").write_text(base + "\n".join(lines) + "\n")
    # The mutated copy must be what `import roompose` finds (it precedes the editable install).
    (d / "mutants" / "src").mkdir(parents=True)
    (d / "plugins").mkdir()
    (d / "plugins" / "_mutate_order.py").write_text(_ORDER_PLUGIN)
    return d


def _results(d: Path, env: dict[str, str]) -> dict[str, str]:
    out = subprocess.run(
        [sys.executable, "-m", "mutmut", "results", "--all", "true"],
        cwd=d, env=env, capture_output=True, text=True, check=False,
    )
    got: dict[str, str] = {}
    for line in out.stdout.splitlines():
        m = _RESULT.match(line)
        if m:
            got[m.group(1)] = m.group(2).strip()
    return got


def run_package(name: str, minutes: float, jobs: int, *, resume: bool = False,
                previous: dict[str, object] | None = None) -> dict[str, object]:
    """Run (or resume, or recheck against ``previous``) one package; its summary entry."""
    mutate, tests = _targets(name)
    recheck = previous is not None
    d = _scratch(name, mutate, tests, resume=resume)
    env = {**os.environ, "NO_COLOR": "1", "PYTEST_PLUGINS": "_mutate_order",
           "PYTHONPATH": os.pathsep.join([str(d / "mutants" / "src"), str(d / "plugins")])}
    env.pop("MUTANT_UNDER_TEST", None)
    names: list[str] = []
    if previous is not None:
        names = [*previous["survived"], *previous["no_tests"]]  # type: ignore[misc]
        if not names:
            return previous
    t0 = time.monotonic()
    log = (d / "mutmut.log").open("a" if resume else "w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "mutmut", "run", "--max-children", str(jobs), *names],
        cwd=d, env=env, stdout=log, stderr=subprocess.STDOUT,
        # A job started in the background by a shell inherits SIGINT ignored; mutmut must get
        # it back, or the interrupt at the time cap would not stop it.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    capped = False
    try:
        proc.wait(timeout=minutes * 60)
    except subprocess.TimeoutExpired:
        capped = True
        # mutmut records each verdict as it comes; an interrupt stops the workers cleanly.
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    log.close()
    res = _results(d, env)
    if previous is not None:
        # Keep every verdict of the previous run but those rechecked now.
        old: dict[str, str] = {k: "killed" for k in previous["killed_names"]}  # type: ignore[attr-defined]
        old.update({k: "not checked" for k in previous["not_done"]})  # type: ignore[attr-defined]
        old.update({k: "survived" for k in previous["survived"]})  # type: ignore[attr-defined]
        old.update({k: "no tests" for k in previous["no_tests"]})  # type: ignore[attr-defined]
        old.update({k: v for k, v in res.items() if k in set(names) and v != "not checked"})
        res = old
    killed = sorted(k for k, v in res.items() if v in KILLED)
    survived = sorted(k for k, v in res.items() if v == "survived")
    untested = sorted(k for k, v in res.items() if v == "no tests")
    other = sorted(k for k in res if k not in set(killed) | set(survived) | set(untested))
    checked = len(killed) + len(survived) + len(untested)
    return {
        "package": name,
        "mode": "recheck" if recheck else "resume" if resume else "run",
        "seconds": round(time.monotonic() - t0),
        "capped": capped,
        "exit_code": proc.returncode,
        "mutants": len(res),
        "checked": checked,
        "killed": len(killed),
        "survived": survived,
        "no_tests": untested,
        "not_done": other,
        "kill_ratio": round(len(killed) / checked, 4) if checked else None,
        "killed_names": killed,
        "log": str((d / "mutmut.log").relative_to(ROOT)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("packages", nargs="*", default=list(PACKAGES),
                    help=f"packages ({', '.join(PACKAGES)}) or modules (core/room)")
    ap.add_argument("--minutes", type=float, default=30.0,
                    help="time cap for all packages together (default 30)")
    ap.add_argument("--jobs", type=int, default=2, help="mutants tested in parallel (default 2)")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true",
                      help="continue a capped run in its scratch project (mutants not checked yet)")
    mode.add_argument("--recheck", action="store_true",
                      help="fresh scratch project; rerun only the last run's survivors")
    args = ap.parse_args(argv)
    for name in args.packages:
        _targets(name)
    try:
        import mutmut  # noqa: F401
    except ImportError:
        print("mutmut is not installed: pip install -e '.[mutate]'", file=sys.stderr)
        return 2
    BUILD.mkdir(parents=True, exist_ok=True)
    path = BUILD / "summary.json"
    kept: dict[str, dict[str, object]] = {}
    if path.exists():
        kept = {str(e["package"]): e for e in json.loads(path.read_text())}
    deadline = time.monotonic() + args.minutes * 60
    for i, name in enumerate(args.packages):
        left = (deadline - time.monotonic()) / 60
        share = left / (len(args.packages) - i)
        previous = None
        if args.recheck:
            if name not in kept:
                raise SystemExit(f"no previous run of {name} in {path.relative_to(ROOT)}")
            previous = kept[name]
            if "killed_names" not in previous:
                raise SystemExit(f"the last run of {name} predates --recheck; run it again")
        r = run_package(name, share, args.jobs, resume=args.resume, previous=previous)
        # Written after every package, over the file as it is now (another run of another
        # package may have written it meanwhile): a later failure keeps the earlier figures.
        if path.exists():
            kept = {str(e["package"]): e for e in json.loads(path.read_text())}
        kept[name] = r
        path.write_text(json.dumps(list(kept.values()), indent=2) + "\n")
        ratio = "n/a" if r["kill_ratio"] is None else f"{100 * float(r['kill_ratio']):.1f} %"  # type: ignore[arg-type]
        print(f"{name}: {r['killed']} killed of {r['checked']} checked ({r['mutants']} mutants,"
              f" {len(r['not_done'])} not checked) → kill ratio {ratio}"  # type: ignore[arg-type]
              f" [{r['mode']}, {r['seconds']} s]"
              + ("  [time cap hit: the rest not checked; --resume continues]" if r["capped"] else ""))
        for k in r["survived"]:  # type: ignore[attr-defined]
            print(f"    survived  {k}")
        for k in r["no_tests"]:  # type: ignore[attr-defined]
            print(f"    no tests  {k}")
    print(f"details: python -m mutmut show NAME, run inside {BUILD.relative_to(ROOT)}/<package>")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
