"""The ``ifmatch`` command line.

Each feature module that has a subcommand defines ``add_cli(subparsers)``, which adds its parser(s) and sets
``func`` (a callable taking the parsed ``argparse.Namespace`` and returning an exit code or None). Modules
listed under ``"data"`` register below ``ifmatch data``.

:func:`run` is the one place where errors become one line on stderr and exit status 2 (``ifmatch`` and
``python -m ifmatch.bench`` both go through it): a bad option value (argparse's own errors, and the
:class:`~ifmatch.errors.IfmatchError`, ``OSError`` or ``ValueError`` raised while the parser is built or the
arguments are parsed), and the ``IfmatchError`` / ``OSError`` that a command raises on purpose. Set
``IFMATCH_DEBUG=1`` to see the traceback instead. ``ifmatch --version`` and ``ifmatch --help`` work even when
the commands cannot be registered (e.g. a bad ``IFMATCH_MODE``): they then say why.

The option types below (:func:`positive_int`, :func:`int_list`, :func:`device`, ...) turn a bad value into
argparse's one-line error; commands share them.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Sequence

from . import __version__
from .errors import IfmatchError
from .threads import configure_threads

__all__ = ["COMMAND_MODULES", "ArgumentParser", "build_parser", "run", "main", "positive_int", "nonnegative_int",
           "int_list", "name_list", "preset_name", "device"]

# (group, module): group None means a top-level subcommand, "data" means `ifmatch data <name>`.
COMMAND_MODULES: list[tuple[str | None, str]] = [
    ("data", "ifmatch.data.humans"),
    ("data", "ifmatch.data.variants"),
    ("data", "ifmatch.data.openworld"),
    (None, "ifmatch.data.sampling"),
    (None, "ifmatch.commands"),  # train, match
    (None, "ifmatch.eval.benchmark"),
    (None, "ifmatch.studies.experiments"),
    (None, "ifmatch.studies.demo"),
]
DESCRIPTION = "Dense non-rigid shape matching with implicit field supervision (ECCV 2022)."


class ArgumentParser(argparse.ArgumentParser):
    """argparse with a one-line error: ``PROG: error: MESSAGE`` on stderr, exit status 2 (no usage block).

    Subparsers inherit the class, so every ``ifmatch`` subcommand reports a bad option this way.
    """

    def error(self, message: str):  # noqa: D102  (argparse's hook)
        self.exit(2, f"{self.prog}: error: {message.strip().splitlines()[0]}\n")


def _bare_parser(epilog: str | None = None) -> ArgumentParser:
    parser = ArgumentParser(prog="ifmatch", description=DESCRIPTION, epilog=epilog)
    parser.add_argument("--version", action="version", version=f"ifmatch {__version__}")
    parser.add_argument("--threads", type=int, default=None, metavar="N",
                        help="torch threads (default: IFMATCH_THREADS, else 1; see docs/threads.md)")
    return parser


def build_parser() -> ArgumentParser:
    """The ``ifmatch`` parser with every module of :data:`COMMAND_MODULES` registered."""
    parser = _bare_parser()
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    data = sub.add_parser("data", help="make data sets: synthetic humans, corrupted benchmark variants")
    data_sub = data.add_subparsers(dest="data_command", metavar="WHAT")
    data.set_defaults(func=lambda args: (data.print_help(), 2)[1])
    groups = {None: sub, "data": data_sub}
    for group, name in COMMAND_MODULES:
        importlib.import_module(name).add_cli(groups[group])
    return parser


def _one_line(exc: BaseException) -> str:
    msg = str(exc).strip().splitlines()
    return msg[0] if msg else type(exc).__name__


def _fail(prog: str, exc: BaseException) -> int:
    if os.environ.get("IFMATCH_DEBUG"):
        raise exc
    print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
    return 2


def run(build: Callable[[], argparse.ArgumentParser], argv: Sequence[str] | None = None, *, prog: str = "ifmatch",
        bare: Callable[[str], argparse.ArgumentParser] | None = None) -> int:
    """Parse ``argv`` with ``build()``'s parser and call the chosen ``func``; the exit status.

    ``bare(epilog)``, if given, is a parser without the commands for ``--help`` / ``--version`` when
    ``build`` itself fails (its error goes into the epilog).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        parser = build()
    except (IfmatchError, OSError, ValueError) as exc:  # e.g. a bad IFMATCH_MODE met while registering
        if bare is not None and argv[:1] and argv[0] in ("-h", "--help", "--version"):
            bare(f"The commands are unavailable: {_one_line(exc)}").parse_args(argv[:1])
        return _fail(prog, exc)
    try:
        args = parser.parse_args(argv)
    except (IfmatchError, OSError, ValueError) as exc:
        return _fail(prog, exc)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        configure_threads(getattr(args, "threads", None))
        code = args.func(args)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except (IfmatchError, OSError) as exc:
        return _fail(prog, exc)
    return int(code or 0)


def main(argv: Sequence[str] | None = None) -> int:
    """``ifmatch ...``: run one command; the exit status (2 with one line on stderr for bad input)."""
    return run(build_parser, argv, prog="ifmatch", bare=_bare_parser)


# ----------------------------------------------------------------------------------------------------------
# option types: a bad value is argparse's one-line error (argparse.ArgumentTypeError). config and torch are
# imported when a value is checked, not with this module: cli must import nothing that can fail before run().
# ----------------------------------------------------------------------------------------------------------
def _int(text: str, what: str) -> int:
    try:
        return int(str(text).strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None


def positive_int(text: str) -> int:
    """An integer >= 1."""
    v = _int(text, "a positive integer")
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive integer")
    return v


def nonnegative_int(text: str) -> int:
    """An integer >= 0."""
    v = _int(text, "an integer >= 0")
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer >= 0")
    return v


def int_list(text: str) -> list[int]:
    """Comma-separated positive integers, e.g. ``100,500``."""
    what = "a comma-separated list of positive integers"
    parts = [p.strip() for p in str(text).split(",")]
    if not all(parts):
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
    values = [_int(p, what) for p in parts]
    if min(values) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
    return values


def name_list(choices: Sequence[str], what: str) -> Callable[[str], list[str]]:
    """An option type: comma-separated names, each one of ``choices``, none twice (``what`` names them)."""

    def parse(text: str) -> list[str]:
        names = [p.strip() for p in str(text).split(",")]
        bad = [n for n in names if n not in choices]
        if bad:
            raise argparse.ArgumentTypeError(f"unknown {what} {', '.join(map(repr, bad))}; choose from "
                                             f"{', '.join(choices)}")
        if len(set(names)) != len(names):
            raise argparse.ArgumentTypeError(f"{text!r} names the same {what} twice")
        return names

    parse.__name__ = f"{what} list"
    return parse


def preset_name(text: str) -> str:
    """The name of a config preset (:data:`ifmatch.config.PRESETS`)."""
    from .config import PRESETS

    if text not in PRESETS:
        raise argparse.ArgumentTypeError(f"unknown preset {text!r}; choose from {', '.join(sorted(PRESETS))}")
    return text


def device(text: str) -> str:
    """A torch device this machine has: ``cpu``, ``cuda`` or ``cuda:N`` (returned as given)."""
    import torch

    try:
        d = torch.device(text)
    except (RuntimeError, ValueError):
        raise argparse.ArgumentTypeError(f"unknown device {text!r}; use cpu, cuda or cuda:N") from None
    if d.type == "cpu":
        return text
    if d.type != "cuda":
        raise argparse.ArgumentTypeError(f"device {text!r} is not supported; use cpu, cuda or cuda:N")
    if not torch.cuda.is_available():
        raise argparse.ArgumentTypeError(f"device {text!r}: this torch build sees no CUDA device")
    if d.index is not None and d.index >= torch.cuda.device_count():
        raise argparse.ArgumentTypeError(f"device {text!r}: only {torch.cuda.device_count()} CUDA device(s)")
    return text


if __name__ == "__main__":
    raise SystemExit(main())
