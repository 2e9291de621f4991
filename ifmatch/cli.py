"""The ``ifmatch`` command line.

Each feature module that has a subcommand defines ``add_cli(subparsers)``, which adds its parser(s) and sets
``func`` (a callable taking the parsed ``argparse.Namespace`` and returning an exit code or None). Modules
listed under ``"data"`` register below ``ifmatch data``. Errors this package raises on purpose
(:class:`~ifmatch.errors.IfmatchError`) and OS errors on user files become one line on stderr and exit
status 2; set ``IFMATCH_DEBUG=1`` to see the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys

from . import __version__
from .errors import IfmatchError
from .threads import configure_threads

# (group, module): group None means a top-level subcommand, "data" means `ifmatch data <name>`.
COMMAND_MODULES: list[tuple[str | None, str]] = [
    ("data", "ifmatch.data.humans"),
    ("data", "ifmatch.data.corrupt"),
    (None, "ifmatch.data.sampling"),
    (None, "ifmatch.train"),
    (None, "ifmatch.match"),
    (None, "ifmatch.eval.benchmark"),
    (None, "ifmatch.studies.experiments"),
    (None, "ifmatch.studies.demo"),
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ifmatch",
        description="Dense non-rigid shape matching with implicit field supervision (ECCV 2022).",
    )
    parser.add_argument("--version", action="version", version=f"ifmatch {__version__}")
    parser.add_argument("--threads", type=int, default=None, metavar="N",
                        help="torch threads (default: IFMATCH_THREADS, else 1; see docs/threads.md)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    data = sub.add_parser("data", help="make data sets: synthetic humans, corrupted benchmark variants")
    data_sub = data.add_subparsers(dest="data_command", metavar="WHAT")
    data.set_defaults(func=lambda args: (data.print_help(), 2)[1])
    groups = {None: sub, "data": data_sub}
    for group, name in COMMAND_MODULES:
        if importlib.util.find_spec(name) is None:  # not written yet
            continue
        module = importlib.import_module(name)
        if hasattr(module, "add_cli"):
            module.add_cli(groups[group])
    return parser


def _one_line(exc: BaseException) -> str:
    msg = str(exc).strip().splitlines()
    return msg[0] if msg else type(exc).__name__


def main(argv: list[str] | None = None) -> int:
    try:  # building the parser reads IFMATCH_MODE (default sizes in --help): a bad value is one line too
        parser = build_parser()
    except IfmatchError as exc:
        if os.environ.get("IFMATCH_DEBUG"):
            raise
        print(f"ifmatch: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        configure_threads(args.threads)
        code = args.func(args)
    except KeyboardInterrupt:
        print("ifmatch: interrupted", file=sys.stderr)
        return 130
    except (IfmatchError, OSError) as exc:
        if os.environ.get("IFMATCH_DEBUG"):
            raise
        print(f"ifmatch: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    return int(code or 0)


if __name__ == "__main__":
    raise SystemExit(main())
