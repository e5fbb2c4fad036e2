"""Run tests of the working tree against the survivors of a ``make mutate`` run, in one process.

After writing a test for some survivors, ``--recheck`` answers for the whole package but starts
with mutmut's stats and clean runs (about five minutes each on ``core/``). This answers for the
test file alone within seconds: it imports the scratch project's mutated sources, collects the
given tests once, and for each mutant switches it on (mutmut's ``set_mutant_under_test``, which
the trampolines read on every call) and runs the tests until one fails. A test that takes
longer than 20 s under a mutant counts as killing it (a mutant that loops).

Usage (from the repository's root):
``python scripts/mutate_try.py core/prefilter [--names FILE] -- tests/test_prefilter.py``
(the package or module as given to ``scripts/mutate.py``; the mutants: the survivors and
untested of its entry in ``build/mutate/summary.json``, or one name a line from FILE).
Prints ``killed`` or ``SURVIVES`` per mutant and the count. Not a replacement for a mutmut
run: figures in docs/testing.md say which of the two they come from.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "mutate"


class _Timeout(Exception):
    pass


def _alarm(*_: object) -> None:
    raise _Timeout


def main() -> int:
    argv = sys.argv[1:]
    tests = argv[argv.index("--") + 1 :] if "--" in argv else []
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("package", help="as given to scripts/mutate.py (core/prefilter, nav350, ...)")
    ap.add_argument("--names", type=Path, help="mutant names, one a line (default: the summary's)")
    args = ap.parse_args(argv[: argv.index("--")] if "--" in argv else argv)
    if not tests:
        ap.error("give the tests to run after --")
    scratch = BUILD / args.package.replace("/", "-").replace(",", "+")
    if args.names:
        names = [n.strip() for n in args.names.read_text().splitlines() if n.strip()]
    else:
        entry = {e["package"]: e for e in json.loads((BUILD / "summary.json").read_text())}[args.package]
        names = [*entry["survived"], *entry["no_tests"]]
    # The mutated sources first; the repository's root for ``tests.helpers``.
    sys.path[:0] = [str(scratch / "mutants" / "src"), str(ROOT)]
    os.chdir(ROOT)
    import pytest
    from _pytest.runner import runtestprotocol
    from mutmut.mutation.trampoline import set_mutant_under_test

    signal.signal(signal.SIGALRM, _alarm)
    verdicts: dict[str, bool] = {}

    class Loop:
        def pytest_runtestloop(self, session: Any) -> bool:
            if not session.items or session.testsfailed:
                raise SystemExit("no tests collected, or collection failed")
            for name in names:
                set_mutant_under_test(name)
                dead = False
                for item in session.items:
                    signal.alarm(20)
                    try:
                        dead = any(r.failed for r in runtestprotocol(item, nextitem=None, log=False))
                    except _Timeout:
                        dead = True
                    finally:
                        signal.alarm(0)
                    if dead:
                        break
                verdicts[name] = dead
                print(("killed   " if dead else "SURVIVES ") + name, flush=True)
            set_mutant_under_test("")
            return True

    pytest.main(["-q", "-p", "no:cacheprovider", "-W", "ignore", *tests], plugins=[Loop()])
    killed = sum(verdicts.values())
    print(f"{killed} of {len(verdicts)} killed by {' '.join(tests)}")
    return 0 if len(verdicts) == len(names) else 1


if __name__ == "__main__":
    raise SystemExit(main())
