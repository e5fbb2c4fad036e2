"""The ``roompose`` command line. Each subcommand lives in ``roompose.commands.<name>``.

A command module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported only when their command runs, so ``roompose record``
does not pay for scikit-learn.
Exit codes: 0 ok, 2 bad usage or input (one-line reason on stderr), 1 other failure.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from roompose import __version__
from roompose.errors import InputError, RoomposeError

COMMANDS: dict[str, str] = {
    "serve": "run the localization service (HTTP, WebSocket, MQTT)",
    "localize": "localize every frame of a recording against a room",
    "survey": "build a reference room from an exploratory recording",
    "emulate": "serve a simulated NAV-350 on TCP",
    "record": "record the raw telegrams of a NAV-350 to a .cola file",
    "sim": "simulate a data set: recording, ground truth and room document",
    "bench": "run the benchmark suite; prints a table and writes JSON",
}


def _load(name: str) -> object:
    return importlib.import_module(f"roompose.commands.{name}")


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="roompose", description="roompose: room localization for NAV-350 vehicles"
    )
    parser.add_argument("--version", action="version", version=f"roompose {__version__}")
    parser.add_argument("--log-level", default="INFO", help="logging level (default INFO)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    # Only the chosen command's module is imported to add its arguments.
    chosen = next((a for a in argv if a in COMMANDS), None)
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            _load(name).add_arguments(p)  # type: ignore[attr-defined]
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(args_list)
    args = parser.parse_args(args_list)
    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        return int(_load(args.command).run(args))  # type: ignore[attr-defined]
    except (InputError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        print(f"roompose {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except RoomposeError as exc:
        print(f"roompose {args.command}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
