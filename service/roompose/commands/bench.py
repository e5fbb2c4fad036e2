"""``roompose bench``: run the benchmark suite, print a table per area and write JSON.

Each area is a module ``roompose.benchmarks.<area>`` with ``run(quick: bool) -> dict`` and
``table(result: dict) -> str``; areas are independent so one can be rerun alone with --only.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import platform
import sys
import time
from pathlib import Path
from typing import Any

from roompose.errors import InputError

HELP = "run the benchmark suite; prints a table and writes JSON"
AREAS = ("codec", "polygon", "sim", "localize", "paper", "service", "mqtt", "realdata", "cluster")
#: Client libraries the benchmarks drive log every request at INFO: keep them out of tables.
QUIET_LOGGERS = ("httpx", "httpcore", "websockets", "aiomqtt", "uvicorn.access")
QUICK_NOTE = (
    "quick run: small sizes and a few seconds per area, to check that every benchmark works. "
    "It measures nothing comparable: no capacity (the service runs 2 sensors, no "
    "sensors-meeting-target figure), no stable percentiles; the figures in README and docs/ "
    "come from full runs (without --quick)."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--only",
        default=",".join(AREAS),
        help=f"comma-separated areas to run (default: all of {', '.join(AREAS)})",
    )
    p.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    p.add_argument(
        "--profile",
        action="store_true",
        help="service area: add a 32-sensor level with a per-stage CPU profile of the service "
        "and its workers",
    )
    p.add_argument(
        "--fleet",
        action="store_true",
        help="cluster area: instead of the failover loop, the largest fleet three instances "
        "on this machine keep tracking at 8 Hz with no drops (written to cluster-fleet.json)",
    )
    p.add_argument(
        "--swapped",
        action="store_true",
        help="realdata area: the map from the odd scans, the even ones localized (another map "
        "of the same places; written to realdata-swapped.json)",
    )
    p.add_argument(
        "--output-dir", default="bench/results", help="where the JSON results go (default bench/results)"
    )


def _machine() -> dict[str, Any]:
    import os

    from roompose.core.align import block_scores

    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        # numba or numpy (ROOMPOSE_KERNELS): the searches' milliseconds depend on it. Not
        # loaded here: the service bench runs the service in this process, and its memory
        # would then count numba's whether the service's main process loads it or not.
        "search_kernel": block_scores.configured_backend(),
    }


def run(args: argparse.Namespace) -> int:
    areas = [a.strip() for a in str(args.only).split(",") if a.strip()]
    unknown = [a for a in areas if a not in AREAS]
    if unknown:
        raise InputError(f"unknown benchmark area {unknown[0]!r}; choose from {', '.join(AREAS)}")
    out_dir = Path(args.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in QUIET_LOGGERS:
        logging.getLogger(name).setLevel(logging.WARNING)
    if args.quick:
        print(QUICK_NOTE + "\n", flush=True)
    print(f"search kernel: {_machine()['search_kernel']} (ROOMPOSE_KERNELS=numpy runs the numpy fallback)\n",
          flush=True)
    failures = 0
    for area in areas:
        print(f"== {area} ==", flush=True)
        t0 = time.perf_counter()
        try:
            mod = importlib.import_module(f"roompose.benchmarks.{area}")
            kw: dict[str, Any] = {"quick": bool(args.quick)}
            if getattr(args, "profile", False) and area == "service":
                kw["profile"] = True
            fleet = bool(getattr(args, "fleet", False)) and area == "cluster"
            if fleet:
                kw["fleet"] = True
            swapped = bool(getattr(args, "swapped", False)) and area == "realdata"
            if swapped:
                kw["swapped"] = True
            result = mod.run(**kw)
        except Exception as exc:  # a broken area must not hide the others' figures
            failures += 1
            print(f"{area}: FAILED: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
            continue
        elapsed = time.perf_counter() - t0
        doc = {
            "area": area,
            "quick": bool(args.quick),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "elapsed_s": round(elapsed, 2),
            "machine": _machine(),
            "result": result,
        }
        suffix = ("-fleet" if fleet else "") + ("-swapped" if swapped else "") + ("-quick" if args.quick else "")
        (out_dir / f"{area}{suffix}.json").write_text(json.dumps(doc, indent=2, default=float) + "\n")
        print(mod.table(result), flush=True)
        print(f"({area}: {elapsed:.1f} s, written to {out_dir / f'{area}{suffix}.json'})\n", flush=True)
    return 1 if failures else 0
