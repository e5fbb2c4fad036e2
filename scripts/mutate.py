"""Mutation testing of the packages the issue-18 probe named: ``make mutate`` (not part of
``make test``). See docs/testing.md.

For each package a scratch project under ``build/mutate/<name>/`` gets a copy of ``service/`` (as
``src/``) and ``tests/`` plus a ``pyproject.toml`` whose ``[tool.mutmut]`` names the package's files and
its test files. mutmut (3.x) first runs those tests once to learn which tests reach which
function (and the pytest plugin ``scripts/mutate_plugin.py``, loaded as ``_mutate_order``, which
test executes which line), then runs, for every mutant, only the tests that executed the mutated
statement (selection by coverage), fastest first: mutmut stops at the first failure, and most
mutants are killed by some quick exact-value test. Afterwards the kill ratio per package (and
per module) and every surviving mutant are printed, and a JSON summary is written to
``build/mutate/summary.json``.

A run cut by the time cap can be continued with
``--resume`` (same scratch project, same sources and tests: only the mutants not checked yet).
After new tests are written, ``--recheck`` lays out a fresh scratch project from the working
tree (``build/mutate/<package>-recheck/``) and runs only the previous run's survivors, untested
and timed-out mutants and the mutants its time cap left unchecked; the other verdicts are kept (an added test cannot un-kill a mutant), and the
run's own scratch project stays for a later ``--resume``. Each package's entry in ``summary.json`` is
replaced, the others' kept.

Usage: ``python scripts/mutate.py [PACKAGE ...] [--minutes N] [--jobs N] [--resume | --recheck]``
(PACKAGE: nav350, core, store, api/auth, a single module such as core/room, or several modules of
one package run together, core/geom,core/types; default: the four packages).
"""

from __future__ import annotations

import argparse
import contextlib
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
        ["tests/test_store.py", "tests/test_store_mapversions.py", "tests/test_store_races.py"],
    ),
    "api/auth": (
        ["src/roompose/api/auth.py"],
        # test_api_poses_fast: GET /poses' fast path checks tokens with bearer_token/allows.
        ["tests/test_api_roles.py", "tests/test_api.py", "tests/test_hostile_browser.py",
         "tests/test_api_poses_fast.py"],
    ),
    "core": (
        ["src/roompose/core/*"],
        [
            "tests/test_core_room.py", "tests/test_fields.py", "tests/test_align_gn.py",
            "tests/test_align_correlative.py", "tests/test_geometric.py", "tests/test_corners.py",
            "tests/test_odometry_core.py", "tests/test_localizer.py", "tests/test_paper_align.py",
            "tests/test_paper_localizer.py", "tests/test_survey.py", "tests/test_core_geom.py",
            "tests/test_core_polycross.py", "tests/test_room_schema.py", "tests/test_track_state.py",
            "tests/test_core_primitives.py", "tests/test_odometry_buffer.py", "tests/test_prefilter.py",
            "tests/test_room_search_reflectors.py", "tests/test_mapping.py",
            "tests/test_filters_oracle.py", "tests/test_scan_geometry_oracle.py",
            "tests/test_roomjson_limits.py", "tests/test_mapping_oracle.py",
            "tests/test_methods_registry.py", "tests/test_corners_oracle.py",
            "tests/test_geometric_oracle.py",
        ],
    ),
}

_RESULT = re.compile(r"^\s+(\S+): (.+)$")
KILLED = ("killed", "timeout", "caught by type check", "segfault")

#: The pytest plugin each scratch project loads as ``_mutate_order`` (through PYTEST_PLUGINS):
#: line coverage per test in the stats run, then per mutant only the tests that executed the
#: mutated statement, fastest first.
_PLUGIN = Path(__file__).with_name("mutate_plugin.py")


#: How the script starts mutmut: its ``.meta`` verdict files written atomically. mutmut rewrites a
#: file's ``.meta`` after every verdict and reads a torn one as empty; the stop at the time cap
#: used to land in such a write now and then and lose every verdict of that file (all of
#: nav350's codec.py in one capped run).
_MUTMUT = """
import os, sys
from mutmut.mutation.data import SourceFileMutationData as Data
_save = Data.save
def save(self):
    final = self.meta_path
    tmp = final.with_name(final.name + ".tmp")
    self.meta_path = tmp
    try:
        _save(self)
    finally:
        self.meta_path = final
    os.replace(tmp, final)
Data.save = save
from mutmut.__main__ import cli
sys.argv[0] = "mutmut"
cli()
"""


def _tests(files: list[str]) -> list[str]:
    """The test files, checked: a renamed one must not drop out of the selection unnoticed."""
    missing = [f for f in files if not (ROOT / f).is_file()]
    if missing:
        raise SystemExit(f"test files not found: {missing}")
    return files


def _targets(name: str) -> tuple[list[str], list[str]]:
    """Files to mutate and tests of a package, or of one module of it (``core/room``), or of
    several modules of one package at once (``core/geom,core/types``: one scratch project, one
    stats run for all of them; the figures are printed per module)."""
    if "," in name:
        parts = [_targets(p) for p in name.split(",")]
        if len({tuple(t) for _, t in parts}) != 1:
            raise SystemExit(f"{name!r}: the modules of one run must belong to one package")
        return [g for m, _ in parts for g in m], parts[0][1]
    if name in PACKAGES:
        return PACKAGES[name][0], _tests(PACKAGES[name][1])
    # A module or subpackage of a package: core/room, core/geom, core/align/gn.
    pkg = next((p for p in PACKAGES if name.startswith(p + "/")), None)
    if pkg is not None:
        where = ROOT / "service" / "roompose" / name
        if where.with_suffix(".py").is_file():
            return [f"src/roompose/{name}.py"], _tests(PACKAGES[pkg][1])
        if where.is_dir():
            return [f"src/roompose/{name}/*"], _tests(PACKAGES[pkg][1])
    raise SystemExit(f"unknown package or module {name!r}; one of {sorted(PACKAGES)} or PKG/MODULE")


def _scratch(name: str, mutate: list[str], tests: list[str], *, resume: bool = False,
             recheck: bool = False) -> Path:
    # A recheck gets a scratch project of its own: the run's project stays for --resume.
    d = BUILD / (name.replace("/", "-").replace(",", "+") + ("-recheck" if recheck else ""))
    if resume:
        if not (d / "mutants").is_dir():
            raise SystemExit(f"nothing to resume in {d.relative_to(ROOT)}")
        (d / "plugins").mkdir(exist_ok=True)
        (d / "plugins" / "_mutate_order.py").write_text(_PLUGIN.read_text())
        return d
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    # As src/roompose: mutmut names mutants by module path from ./, src/ or source/.
    shutil.copytree(ROOT / "service", d / "src",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    shutil.copytree(ROOT / "tests", d / "tests",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    # Files some tests read beside the package (the published schemas, the docs they check).
    for extra in ("openapi", "docs"):
        shutil.copytree(ROOT / extra, d / extra)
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
        "also_copy": ["openapi", "docs"],
        # timeout_multiplier stays at mutmut's 15: its wall-clock limit is multiplier x (the
        # function's tests' time + 1 s), and at 3 store mutants whose tests merely ran slowly on
        # the loaded machine timed out (counted as killed). The limit that cuts a looping
        # mutant is the plugin's, per test and in CPU time (scripts/mutate_plugin.py); mutmut's
        # stays as the ceiling.
    }
    lines = ["", "[tool.mutmut]"]
    for k, v in cfg.items():
        lines.append(f"{k} = {json.dumps(v)}")
    (d / "pyproject.toml").write_text(base + "\n".join(lines) + "\n")
    # The mutated copy must be what `import roompose` finds (it precedes the editable install).
    (d / "mutants" / "src").mkdir(parents=True)
    (d / "plugins").mkdir()
    (d / "plugins" / "_mutate_order.py").write_text(_PLUGIN.read_text())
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
    d = _scratch(name, mutate, tests, resume=resume, recheck=recheck)
    env = {**os.environ, "NO_COLOR": "1", "PYTEST_PLUGINS": "_mutate_order",
           "PYTHONPATH": os.pathsep.join([str(d / "mutants" / "src"), str(d / "plugins")])}
    env.pop("MUTANT_UNDER_TEST", None)
    names: list[str] = []
    if previous is not None:
        # Survivors and untested mutants first in the list; then the ones the last run's time
        # cap left unchecked (mutmut orders them by expected time anyway).
        # Timeouts too: on a loaded machine a slow test run can time out without a mutant's help.
        names = [*previous["survived"], *previous["no_tests"], *previous["not_done"],  # type: ignore[misc]
                 *previous.get("timeouts", [])]
        if not names:
            return previous
    t0 = time.monotonic()
    log = (d / "mutmut.log").open("a" if resume else "w")
    proc = subprocess.Popen(
        [sys.executable, "-c", _MUTMUT, "run", "--max-children", str(jobs), *names],
        cwd=d, env=env, stdout=log, stderr=subprocess.STDOUT,
        # Its own process group, so that the cap can stop mutmut and its workers at once.
        start_new_session=True,
    )
    capped = False
    try:
        proc.wait(timeout=minutes * 60)
    except subprocess.TimeoutExpired:
        capped = True
    finally:
        # Every verdict is on disk as it comes (atomically, see _MUTMUT), so killing the group
        # loses only the mutants in flight. Not SIGINT: mutmut went on starting workers for a
        # minute after one, and a worker outlived it.
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    log.close()
    res = _results(d, env)
    if previous is not None:
        # Keep every verdict of the previous run but those rechecked now.
        old: dict[str, str] = {k: "killed" for k in previous["killed_names"]}  # type: ignore[attr-defined]
        old.update({k: "not checked" for k in previous["not_done"]})  # type: ignore[attr-defined]
        old.update({k: "survived" for k in previous["survived"]})  # type: ignore[attr-defined]
        old.update({k: "no tests" for k in previous["no_tests"]})  # type: ignore[attr-defined]
        old.update({k: "timeout" for k in previous.get("timeouts", [])})  # type: ignore[attr-defined]
        old.update({k: v for k, v in res.items() if k in set(names) and v != "not checked"})
        # Only the mutants the working tree still has (code removed since takes its mutants along).
        res = {k: v for k, v in old.items() if k in res}
    killed = sorted(k for k, v in res.items() if v in KILLED)
    survived = sorted(k for k, v in res.items() if v == "survived")
    untested = sorted(k for k, v in res.items() if v == "no tests")
    other = sorted(k for k in res if k not in set(killed) | set(survived) | set(untested))
    checked = len(killed) + len(survived) + len(untested)
    # Per module (the mutant's name up to the mangled function name).
    by_module: dict[str, dict[str, int]] = {}
    for k, v in res.items():
        m = by_module.setdefault(k.rpartition(".")[0],
                                 {"mutants": 0, "checked": 0, "killed": 0, "timeouts": 0})
        m["mutants"] += 1
        m["checked"] += v in KILLED or v in ("survived", "no tests")
        m["killed"] += v in KILLED
        m["timeouts"] += v == "timeout"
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
        "by_module": dict(sorted(by_module.items())),
        "killed_names": killed,
        "timeouts": sorted(k for k, v in res.items() if v == "timeout"),
        "log": str((d / "mutmut.log").relative_to(ROOT)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("packages", nargs="*", default=list(PACKAGES),
                    help=f"packages ({', '.join(PACKAGES)}) or modules (core/room;"
                    " several of one package in one run: core/geom,core/types)")
    ap.add_argument("--minutes", type=float, default=30.0,
                    help="time cap for all packages together (default 30)")
    ap.add_argument("--jobs", type=int, default=2, help="mutants tested in parallel (default 2)")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true",
                      help="continue a capped run in its scratch project (mutants not checked yet)")
    mode.add_argument("--recheck", action="store_true",
                      help="fresh scratch project; rerun only the last run's survivors (and unchecked)")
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
        print(f"{name}: {r['killed']} killed ({len(r['timeouts'])} of them timeouts) of"  # type: ignore[arg-type]
              f" {r['checked']} checked ({r['mutants']} mutants,"
              f" {len(r['not_done'])} not checked) → kill ratio {ratio}"  # type: ignore[arg-type]
              f" [{r['mode']}, {r['seconds']} s]"
              + ("  [time cap hit: the rest not checked; --resume continues]" if r["capped"] else ""))
        modules: dict[str, dict[str, int]] = r["by_module"]  # type: ignore[assignment]
        if len(modules) > 1:
            for mod, c in modules.items():
                mr = f"{100 * c['killed'] / c['checked']:.1f} %" if c["checked"] else "n/a"
                print(f"    {mod}: {c['killed']} of {c['checked']} checked ({c['mutants']} mutants,"
                      f" {c.get('timeouts', 0)} timeouts) → {mr}")
        for k in r["survived"]:  # type: ignore[attr-defined]
            print(f"    survived  {k}")
        for k in r["no_tests"]:  # type: ignore[attr-defined]
            print(f"    no tests  {k}")
    print(f"details: python -m mutmut show NAME, run inside {BUILD.relative_to(ROOT)}/<package>")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
