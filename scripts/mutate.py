"""Mutation testing of the packages the issue-18 probe named: ``make mutate`` (not part of
``make test``). See docs/testing.md.

For each package a scratch project under ``build/mutate/<name>/`` gets a copy of ``service/`` (as
``src/``) and ``tests/`` plus a ``pyproject.toml`` whose ``[tool.mutmut]`` names the package's files and
its test files. mutmut (3.x) first runs those tests once to learn which tests reach which
function, then runs, for every mutant, only the tests that reached the mutated function
(selection by coverage). Afterwards the kill ratio per package and every surviving mutant are
printed, and a JSON summary is written to ``build/mutate/summary.json``.

Usage: ``python scripts/mutate.py [PACKAGE ...] [--minutes N] [--jobs N]``
(PACKAGE: nav350, core, store, api/auth; default: all four).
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


def _scratch(name: str, mutate: list[str], tests: list[str]) -> Path:
    d = BUILD / name.replace("/", "-")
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


def run_package(name: str, minutes: float, jobs: int) -> dict[str, object]:
    mutate, tests = PACKAGES[name]
    d = _scratch(name, mutate, tests)
    env = {**os.environ, "PYTHONPATH": str(d / "mutants" / "src"), "NO_COLOR": "1"}
    env.pop("MUTANT_UNDER_TEST", None)
    t0 = time.monotonic()
    log = (d / "mutmut.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "mutmut", "run", "--max-children", str(jobs)],
        cwd=d, env=env, stdout=log, stderr=subprocess.STDOUT,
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
    killed = sorted(k for k, v in res.items() if v in ("killed", "timeout", "caught by type check",
                                                       "segfault"))
    survived = sorted(k for k, v in res.items() if v == "survived")
    untested = sorted(k for k, v in res.items() if v == "no tests")
    other = sorted(f"{k} ({v})" for k, v in res.items()
                   if k not in set(killed) | set(survived) | set(untested))
    checked = len(killed) + len(survived) + len(untested)
    return {
        "package": name,
        "seconds": round(time.monotonic() - t0),
        "capped": capped,
        "exit_code": proc.returncode,
        "mutants": len(res),
        "killed": len(killed),
        "survived": survived,
        "no_tests": untested,
        "not_done": other,
        "kill_ratio": round(len(killed) / checked, 4) if checked else None,
        "log": str((d / "mutmut.log").relative_to(ROOT)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("packages", nargs="*", default=list(PACKAGES), choices=list(PACKAGES))
    ap.add_argument("--minutes", type=float, default=30.0,
                    help="time cap for all packages together (default 30)")
    ap.add_argument("--jobs", type=int, default=2, help="mutants tested in parallel (default 2)")
    args = ap.parse_args(argv)
    try:
        import mutmut  # noqa: F401
    except ImportError:
        print("mutmut is not installed: pip install -e '.[mutate]'", file=sys.stderr)
        return 2
    BUILD.mkdir(parents=True, exist_ok=True)
    summary = []
    deadline = time.monotonic() + args.minutes * 60
    for i, name in enumerate(args.packages):
        left = (deadline - time.monotonic()) / 60
        share = left / (len(args.packages) - i)
        r = run_package(name, share, args.jobs)
        summary.append(r)
        ratio = "n/a" if r["kill_ratio"] is None else f"{100 * float(r['kill_ratio']):.1f} %"
        print(f"{name}: {r['killed']} killed of {r['killed'] + len(r['survived']) + len(r['no_tests'])}"  # type: ignore[operator]
              f" checked ({r['mutants']} mutants) → kill ratio {ratio} in {r['seconds']} s"
              + ("  [time cap hit: the rest not checked]" if r["capped"] else ""))
        for k in r["survived"]:  # type: ignore[attr-defined]
            print(f"    survived  {k}")
        for k in r["no_tests"]:  # type: ignore[attr-defined]
            print(f"    no tests  {k}")
    (BUILD / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"details: python -m mutmut show NAME, run inside {BUILD.relative_to(ROOT)}/<package>")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
