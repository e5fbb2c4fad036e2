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

By default each package tests a sample of its mutants (``SAMPLE``; ``--sample N`` sets N for
every package, ``--sample 0`` or ``--all`` tests them all): mutmut generates every mutant, then
the mutmut wrapper below draws N of them uniformly at random (``random.Random`` seeded with
``--seed`` and the package's name; a new seed each run unless given, printed first) and runs only
those. Their kill ratio estimates the package's with a 95 % Wilson interval, printed and kept in
the summary with the seed and the sample's size. mutmut's clean run is skipped after its own
stats run in the same process: both run every selected test on the unmutated code, with ``-x``,
and a failing stats run stops mutmut already.

A run cut by the time cap can be continued with
``--resume`` (same scratch project, same sources and tests: only the mutants not checked yet).
After new tests are written, ``--recheck`` lays out a fresh scratch project from the working
tree (``build/mutate/<package>-recheck/``) and runs only the previous run's survivors, untested
and timed-out mutants and the mutants its time cap left unchecked; the other verdicts are kept (an added test cannot un-kill a mutant), and the
run's own scratch project stays for a later ``--resume``. Both keep the sample of the run they
continue (its ``sample.json`` in the scratch project, or the summary's verdicts). Each package's entry in ``summary.json`` is
replaced, the others' kept.

Usage: ``python scripts/mutate.py [PACKAGE ...] [--minutes N] [--jobs N] [--sample N | --all]
[--seed S] [--resume | --recheck]``
(PACKAGE: nav350, core, store, api/auth, a single module such as core/room, or several modules of
one package run together, core/geom,core/types; default: the four packages).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import secrets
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
            "tests/test_geometric_oracle.py", "tests/test_survey_oracle.py",
            "tests/test_localizer_options.py", "tests/test_localizer_flags.py",
            "tests/test_survey_align.py", "tests/test_localizer_outputs.py",
            "tests/test_survey_sample2.py", "tests/test_align_sample2.py",
            "tests/test_localizer_sample2.py", "tests/test_survey_sample3.py",
            "tests/test_localizer_sample3.py", "tests/test_align_sample3.py",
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

import json, random
import mutmut.__main__ as mm

# mutmut's clean run repeats its stats run's test run: the stats run, with ``-x`` like the clean
# one, runs every selected test on the unmutated code and stops mutmut unless all pass. So after
# a full stats run in this process the clean run is skipped (on core/ it is minutes of the
# budget); after stats loaded from disk (--resume) it runs as before.
_full_stats = []
_stats = mm.run_stats_collection
def run_stats_collection(runner, tests=None):
    _stats(runner, tests)
    if not tests:
        _full_stats.append(True)
mm.run_stats_collection = run_stats_collection
_runner = mm.get_mutant_runner
def get_mutant_runner(*args, **kwargs):
    r = _runner(*args, **kwargs)
    clean = r.run_clean_tests
    r.run_clean_tests = lambda tests: 0 if _full_stats else clean(tests)
    return r
mm.get_mutant_runner = get_mutant_runner

# Sampling (MUTATE_SAMPLE mutants, seeded): drawn after mutmut generated every mutant and before
# any runs, uniformly over all of them (untested ones included), and written to
# MUTATE_SAMPLE_FILE; mutmut then runs only those. A run given mutant names is left alone.
_size = int(os.environ.get("MUTATE_SAMPLE", "0"))
if _size:
    _collect = mm.collect_source_file_mutation_data
    def collect(*, mutant_names):
        mutants, by_path = _collect(mutant_names=mutant_names)
        if mutant_names:
            return mutants, by_path
        names = sorted(name for _, name, _ in mutants)
        chosen = set(random.Random(os.environ["MUTATE_SEED"]).sample(names, min(_size, len(names))))
        with open(os.environ["MUTATE_SAMPLE_FILE"], "w") as f:
            json.dump({"seed": os.environ["MUTATE_SEED"], "total": len(names),
                       "names": sorted(chosen)}, f)
        return [t for t in mutants if t[1] in chosen], by_path
    mm.collect_source_file_mutation_data = collect

sys.argv[0] = "mutmut"
mm.cli()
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


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval (95 % at z = 1.96) for a proportion of ``k`` in ``n`` draws.

    Unlike p ± z·sqrt(p(1-p)/n) it stays inside [0, 1] and does not shrink to nothing at
    p = 1 (a sample with no survivor still leaves room for some in the package). It treats the
    draws as independent, which a sample without replacement from a finite package is not
    quite: the true interval is narrower, so this one errs on the safe side."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def _wait(proc: subprocess.Popen[bytes], log: Path, limit_s: float, t0: float) -> float | None:
    """Wait for mutmut (at most ``limit_s``), watching its log for the start of the mutant runs;
    the seconds from ``t0`` to that start (None if it never started)."""
    started: float | None = None
    seen = log.stat().st_size  # a resumed run's log goes on after the last run's
    while proc.poll() is None and time.monotonic() - t0 < limit_s:
        time.sleep(1)
        if started is None:
            with log.open("rb") as f:
                f.seek(max(0, seen - 40))
                chunk = f.read()
                seen = f.tell()
            if b"Running mutation testing" in chunk:
                started = time.monotonic() - t0
    return started


def _sample_file(d: Path) -> Path:
    return d / "sample.json"


def run_package(name: str, minutes: float, jobs: int, *, resume: bool = False,
                previous: dict[str, object] | None = None, sample: int = 0,
                seed: str = "") -> dict[str, object]:
    """Run (or resume, or recheck against ``previous``) one package; its summary entry.

    ``sample`` > 0: a fresh run tests only that many of the package's mutants, drawn uniformly
    with ``seed`` (a resume or recheck keeps the sample of the run it continues)."""
    mutate, tests = _targets(name)
    recheck = previous is not None
    d = _scratch(name, mutate, tests, resume=resume, recheck=recheck)
    env = {**os.environ, "NO_COLOR": "1", "PYTEST_PLUGINS": "_mutate_order",
           "PYTHONPATH": os.pathsep.join([str(d / "mutants" / "src"), str(d / "plugins")])}
    env.pop("MUTANT_UNDER_TEST", None)
    for k in ("MUTATE_SAMPLE", "MUTATE_SEED", "MUTATE_SAMPLE_FILE"):
        env.pop(k, None)
    names: list[str] = []
    drawn: dict[str, object] | None = None  # the sample: seed, total, names
    if previous is not None:
        # Survivors and untested mutants first in the list; then the ones the last run's time
        # cap left unchecked (mutmut orders them by expected time anyway).
        # Timeouts too: on a loaded machine a slow test run can time out without a mutant's help.
        names = [*previous["survived"], *previous["no_tests"], *previous["not_done"],  # type: ignore[misc]
                 *previous.get("timeouts", [])]
        drawn = previous.get("sample")  # type: ignore[assignment]
        if not names:
            return previous
    elif resume and _sample_file(d).exists():
        # Only the sample's mutants not checked yet: without names mutmut would go on to every
        # mutant without a verdict, the ones outside the sample too.
        drawn = json.loads(_sample_file(d).read_text())
        res0 = _results(d, env)
        names = [k for k in drawn["names"] if res0.get(k, "not checked") == "not checked"]  # type: ignore[union-attr]
    elif sample > 0 and not resume:
        env.update(MUTATE_SAMPLE=str(sample), MUTATE_SEED=seed,
                   MUTATE_SAMPLE_FILE=str(_sample_file(d)))
    t0 = time.monotonic()
    log = (d / "mutmut.log").open("a" if resume else "w")
    capped = False
    code: int | None = 0
    setup_s: float | None = None
    if not (resume and drawn is not None and not names):
        proc = subprocess.Popen(
            [sys.executable, "-c", _MUTMUT, "run", "--max-children", str(jobs), *names],
            cwd=d, env=env, stdout=log, stderr=subprocess.STDOUT,
            # Its own process group, so that the cap can stop mutmut and its workers at once.
            start_new_session=True,
        )
        try:
            setup_s = _wait(proc, d / "mutmut.log", minutes * 60, t0)
            capped = proc.poll() is None
        finally:
            # Every verdict is on disk as it comes (atomically, see _MUTMUT), so killing the group
            # loses only the mutants in flight. Not SIGINT: mutmut went on starting workers for a
            # minute after one, and a worker outlived it.
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        code = proc.returncode
    log.close()
    res = _results(d, env)
    total = len(res)
    if drawn is None and previous is None and _sample_file(d).exists():
        drawn = json.loads(_sample_file(d).read_text())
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
    elif drawn is not None:
        # The mutants outside the sample are neither checked nor "not checked": not drawn.
        chosen = set(drawn["names"])  # type: ignore[call-overload]
        res = {k: v for k, v in res.items() if k in chosen}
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
    # A sample that drew every mutant is the exhaustive run.
    sampled = drawn is not None and len(res) < total
    lo, hi = wilson(len(killed), checked)
    return {
        "package": name,
        "mode": "recheck" if recheck else "resume" if resume else "run",
        "seconds": round(time.monotonic() - t0),
        # Until the first mutant: generating the mutants, the stats run (and the clean run after
        # loaded stats), the forced-fail run: the fixed cost of a package, whatever the sample.
        "setup_seconds": None if setup_s is None else round(setup_s),
        "capped": capped,
        "exit_code": code,
        # Every mutant mutmut generated for the package; "sampled" of them were drawn (all of
        # them in an exhaustive run), and the other counts are of those.
        "mutants": total,
        "sampled": len(res),
        "sample": ({"seed": drawn["seed"], "size": len(res)}
                   if sampled and drawn is not None else None),
        "checked": checked,
        "killed": len(killed),
        "survived": survived,
        "no_tests": untested,
        "not_done": other,
        "kill_ratio": round(len(killed) / checked, 4) if checked else None,
        # The 95 % interval of the package's kill ratio that the sample gives (None: every
        # mutant was drawn, the ratio is the package's own). Only for a sample checked in
        # full: mutmut runs the fastest mutants first, so a capped sample's checked part is no
        # longer uniform.
        "interval": [round(lo, 4), round(hi, 4)] if sampled and not other else None,
        "by_module": dict(sorted(by_module.items())),
        "killed_names": killed,
        "timeouts": sorted(k for k, v in res.items() if v == "timeout"),
        "log": str((d / "mutmut.log").relative_to(ROOT)),
    }


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def report(r: dict[str, object]) -> None:
    """Print one package's figures and every survivor of it."""
    name = r["package"]
    ratio = "n/a" if r["kill_ratio"] is None else _pct(float(r["kill_ratio"]))  # type: ignore[arg-type]
    sample: dict[str, object] | None = r.get("sample")  # type: ignore[assignment]
    drawn = (f"{r['sampled']} sampled (seed {sample['seed']})" if sample
             else "every one")
    interval: list[float] | None = r.get("interval")  # type: ignore[assignment]
    if interval:
        ratio += f", 95 % interval {_pct(interval[0])} to {_pct(interval[1])}"
    elif sample:
        ratio += " (no interval: part of the sample not checked)"
    print(f"{name}: {r['mutants']} mutants, {drawn}: {r['killed']} killed"
          f" ({len(r['timeouts'])} of them timeouts), {len(r['survived'])} survived,"  # type: ignore[arg-type]
          f" {len(r['no_tests'])} no tests, {len(r['not_done'])} not checked"  # type: ignore[arg-type]
          f" → kill ratio {ratio} [{r['mode']}, {r['seconds']} s"
          + (f", {r['setup_seconds']} s of them before the first mutant"
             if r.get("setup_seconds") is not None else "") + "]"
          + ("  [time cap hit: the rest not checked; --resume continues]" if r["capped"] else ""))
    modules: dict[str, dict[str, int]] = r["by_module"]  # type: ignore[assignment]
    if len(modules) > 1:
        for mod, c in modules.items():
            mr = _pct(c["killed"] / c["checked"]) if c["checked"] else "n/a"
            print(f"    {mod}: {c['killed']} of {c['checked']} checked ({c['mutants']}"
                  f" {'sampled' if sample else 'mutants'}, {c.get('timeouts', 0)} timeouts) → {mr}")
    for k in r["survived"]:  # type: ignore[attr-defined]
        print(f"    survived  {k}")
    for k in r["no_tests"]:  # type: ignore[attr-defined]
        print(f"    no tests  {k}")


#: The default sample per package (``--sample``): sized so that the four packages, each with its
#: stats run, fit the 30 minutes on the 2-core machine (docs/testing.md has the measured run).
SAMPLE = {"nav350": 150, "store": 150, "api/auth": 0, "core": 250}


def _default_sample(name: str) -> int:
    pkg = next(p for p in PACKAGES if name == p or name.startswith(p + "/"))
    return SAMPLE[pkg]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("packages", nargs="*", default=list(PACKAGES),
                    help=f"packages ({', '.join(PACKAGES)}) or modules (core/room;"
                    " several of one package in one run: core/geom,core/types)")
    ap.add_argument("--minutes", type=float, default=30.0,
                    help="time cap for all packages together (default 30)")
    ap.add_argument("--jobs", type=int, default=2, help="mutants tested in parallel (default 2)")
    ap.add_argument("--sample", type=int, default=None, metavar="N",
                    help="test N mutants of each package, drawn at random (default: "
                    + ", ".join(f"{p} {n}" for p, n in SAMPLE.items()) + "); 0: every mutant")
    ap.add_argument("--all", action="store_true", help="every mutant (the same as --sample 0)")
    ap.add_argument("--seed", default=None,
                    help="the sample's seed (default: a new one, printed); the same seed and"
                    " code draw the same mutants")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true",
                      help="continue a capped run in its scratch project (mutants not checked yet)")
    mode.add_argument("--recheck", action="store_true",
                      help="fresh scratch project; rerun only the last run's survivors (and unchecked)")
    args = ap.parse_args(argv)
    if args.sample is not None and args.sample < 0:
        ap.error("--sample must be 0 or more")
    for name in args.packages:
        _targets(name)
    try:
        import mutmut  # noqa: F401
    except ImportError:
        print("mutmut is not installed: pip install -e '.[mutate]'", file=sys.stderr)
        return 2
    seed = args.seed if args.seed is not None else str(secrets.randbelow(10**6))
    if not (args.resume or args.recheck or args.all or args.sample == 0):
        # A new seed by default: a test written against one sample's survivors kills them on a
        # rerun of that sample whatever it does for the rest, so the figure to quote is a fresh
        # sample's; --seed reproduces one.
        print(f"seed {seed} (--seed {seed} draws the same sample again)")
    BUILD.mkdir(parents=True, exist_ok=True)
    path = BUILD / "summary.json"
    kept: dict[str, dict[str, object]] = {}
    if path.exists():
        kept = {str(e["package"]): e for e in json.loads(path.read_text())}
    deadline = time.monotonic() + args.minutes * 60
    done: list[dict[str, object]] = []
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
        size = 0 if args.all else args.sample if args.sample is not None else _default_sample(name)
        # Each package its own draw from the one seed: adding a package leaves the others' alone.
        r = run_package(name, share, args.jobs, resume=args.resume, previous=previous,
                        sample=size, seed=f"{seed}/{name}")
        # Written after every package, over the file as it is now (another run of another
        # package may have written it meanwhile): a later failure keeps the earlier figures.
        if path.exists():
            kept = {str(e["package"]): e for e in json.loads(path.read_text())}
        kept[name] = r
        path.write_text(json.dumps(list(kept.values()), indent=2) + "\n")
        report(r)
        done.append(r)
    if len(done) > 1:
        print()
        print("package | mutants | sampled | killed | survived | no tests | not checked"
              " | kill ratio | 95 % interval")
        for r in done:
            iv = r.get("interval")
            ivs = f"{_pct(iv[0])} to {_pct(iv[1])}" if iv else "-"  # type: ignore[index]
            kr = r["kill_ratio"]
            print(f"{r['package']} | {r['mutants']} | {r['sampled']} | {r['killed']}"
                  f" | {len(r['survived'])} | {len(r['no_tests'])} | {len(r['not_done'])}"  # type: ignore[arg-type]
                  f" | {'n/a' if kr is None else _pct(float(kr))} | {ivs}")  # type: ignore[arg-type]
    print(f"details: python -m mutmut show NAME, run inside {BUILD.relative_to(ROOT)}/<package>")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
