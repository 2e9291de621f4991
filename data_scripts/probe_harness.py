"""The harness of ``data_scripts/probe_inputs.py``: run one probe in a child process, judge it by a rule.

A probe runs in a forked child of the probing interpreter (which has imported ``ifmatch`` once, so each probe
costs its own work, not a 30 s torch import on a loaded machine): :func:`run_cli` calls ``ifmatch.cli.main``
with ``argv`` exactly as ``python -m ifmatch ARGV`` does (an exception that escapes it is printed as the
interpreter would, traceback and exit status 1), :func:`run_api` calls a library function, and
:func:`run_subprocess` starts a real ``python -m ifmatch`` where the environment must be read at start-up.
Each child has a hang guard: past ``timeout`` seconds it is killed and the probe fails as a hang.

The rules (:func:`one_line_error`, :func:`valid`, :func:`error_or_valid`) are the project's contract for bad
input: exit status 2 and a single stderr line without "Traceback" (a message that names the problem, never
Python's internals), or the stated valid outcome.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

# phrases of Python's internals that a user-facing message must not show (issue 15 item 6's "unclear" ones)
INTERNALS = ("Traceback", "not enough values to unpack", "cannot reshape", "invalid literal", "has no attribute",
             "could not convert", "is out of bounds", "KeyError", "NoneType", "object is not", "unhashable",
             "MemoryError", "must be finite", "list index", "Errno")
MAX_MESSAGE = 400


@dataclass
class Outcome:
    """What a child did: exit status (124 = killed by the hang guard), its stderr and stdout, seconds."""

    rc: int
    stderr: str
    stdout: str
    seconds: float
    value: str = ""  # run_api: the child's one-line description of a valid result

    def lines(self) -> list[str]:
        return [ln for ln in self.stderr.replace("\r", "\n").splitlines() if ln.strip()]

    def message(self) -> str:
        ls = self.lines()
        if "Traceback" in self.stderr:
            return "TRACEBACK: " + (ls[-1] if ls else "")
        return " | ".join(ls)[:240] if ls else "(no stderr)"


@dataclass
class Probe:
    """One probe: its id, area, input, expectation, and the verdict once run."""

    pid: str
    area: str
    input: str
    expected: str
    check: Callable[[], tuple[bool, str]]
    needs: str = ""  # "checkpoint": needs the format-2 checkpoint module (pending without it)
    status: str = "NOT RUN"
    got: str = ""
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)


def _child(work: Path, env: dict | None, uid: int | None, out_path: Path, err_path: Path) -> None:
    """In the forked child: cwd, environment, user, and stdout/stderr into files."""
    os.chdir(work)
    if env:
        for k, v in env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    out = os.open(out_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    err = os.open(err_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(out, 1)
    os.dup2(err, 2)
    # a host that replaced sys.stdout/stderr (pytest's capture) must not swallow the child's output
    sys.stdout = open(1, "w", buffering=1, closefd=False, errors="replace")
    sys.stderr = open(2, "w", buffering=1, closefd=False, errors="replace")
    if uid is not None:
        os.setgid(uid)
        os.setuid(uid)


def fork_run(body: Callable[[], int], work: Path, *, timeout: float = 300, env: dict | None = None,
             uid: int | None = None, kill_after: float | None = None, until: Callable[[], bool] | None = None,
             value_file: Path | None = None) -> Outcome:
    """Run ``body()`` (returns the exit status) in a forked child; kill it past ``timeout`` (rc 124).

    ``kill_after`` seconds (or as soon as ``until()`` is true, polled), the child is killed with SIGKILL
    on purpose (rc -9): what ``kill -9`` does to a running command.
    """
    tag = f"{os.getpid()}-{time.monotonic_ns()}"
    out_path, err_path = work / f".probe-{tag}.out", work / f".probe-{tag}.err"
    sys.stdout.flush()
    sys.stderr.flush()
    t0 = time.perf_counter()
    pid = os.fork()
    if pid == 0:  # child
        code = 1
        try:
            _child(work, env, uid, out_path, err_path)
            code = body()
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        except BaseException:  # what the interpreter prints for an exception that escapes main()
            traceback.print_exc()
            code = 1
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(code if isinstance(code, int) else 1)
    rc, killed = None, False
    while rc is None:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            rc = os.waitstatus_to_exitcode(status)
            break
        dt = time.perf_counter() - t0
        if killed:  # sent: wait for it, never ask until() again
            pass
        elif (kill_after is not None and dt >= kill_after) or (until is not None and until()):
            os.kill(pid, signal.SIGKILL)
            killed = True
        elif dt > timeout:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            rc = 124
            break
        time.sleep(0.02)
    seconds = time.perf_counter() - t0
    read = lambda p: p.read_text(errors="replace") if p.exists() else ""  # noqa: E731
    o = Outcome(rc, read(err_path), read(out_path), seconds)
    if value_file is not None and value_file.exists():
        o.value = value_file.read_text().strip()
        value_file.unlink()
    for p in (out_path, err_path):
        p.unlink(missing_ok=True)
    return o


def run_cli(argv: list[str], work: Path, **kw) -> Outcome:
    """``python -m ifmatch ARGV`` in a forked child (``ifmatch.cli.main``, as ``ifmatch/__main__.py`` calls it)."""
    from ifmatch import cli

    return fork_run(lambda: cli.main([str(a) for a in argv]), work, **kw)


def run_api(fn: Callable[[], str], work: Path, **kw) -> Outcome:
    """``fn()`` in a forked child: its return value describes a valid result; an ``IfmatchError`` is printed
    as the CLI would print it (one line, exit 2), anything else escapes as a traceback (exit 1)."""
    from ifmatch.errors import IfmatchError

    value_file = work / f".probe-value-{time.monotonic_ns()}"

    def body() -> int:
        try:
            value = fn()
        except IfmatchError as exc:
            print(f"ifmatch: error: {str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__}",
                  file=sys.stderr)
            return 2
        value_file.write_text(str(value))
        return 0

    return fork_run(body, work, value_file=value_file, **kw)


def run_subprocess(argv: list[str], work: Path, *, env: dict | None = None, timeout: float = 600) -> Outcome:
    """A real ``python -m ifmatch ARGV`` (for what is read once at interpreter start-up)."""
    e = dict(os.environ)
    for k, v in (env or {}).items():
        if v is None:
            e.pop(k, None)
        else:
            e[k] = v
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-m", "ifmatch", *map(str, argv)], cwd=work, env=e, capture_output=True,
                           text=True, timeout=timeout)
        return Outcome(p.returncode, p.stderr, p.stdout, time.perf_counter() - t0)
    except subprocess.TimeoutExpired as exc:
        return Outcome(124, str(exc.stderr or ""), str(exc.stdout or ""), time.perf_counter() - t0)


# ----------------------------------------------------------------------------------------------------------
# rules
# ----------------------------------------------------------------------------------------------------------
def one_line_error(o: Outcome, must: str | None = None, must_not: tuple[str, ...] = ()) -> tuple[bool, str]:
    """Exit 2, exactly one stderr line, no traceback nor Python internals, at most MAX_MESSAGE characters,
    matching the regular expression ``must`` (case-insensitive) if given."""
    ls = o.lines()
    got = f"exit {o.rc}: {o.message()}"
    if o.rc == 124:
        return False, f"HANG (killed after {o.seconds:.0f} s)"
    if o.rc != 2 or len(ls) != 1:
        return False, got + (f" [{len(ls)} stderr lines]" if len(ls) != 1 else "")
    msg = ls[0]
    bad = [w for w in INTERNALS + tuple(must_not) if w.lower() in msg.lower()]
    if bad:
        return False, got + f" [shows {bad[0]!r}]"
    if len(msg) > MAX_MESSAGE:
        return False, got + f" [{len(msg)} characters]"
    if must and not re.search(must, msg, re.I):
        return False, got + f" [does not say /{must}/]"
    return True, got


def valid(o: Outcome, ok: Callable[[Outcome], tuple[bool, str]] | None = None) -> tuple[bool, str]:
    """Exit 0 (and ``ok(o)``, if given, true)."""
    if o.rc != 0:
        return False, f"exit {o.rc}: {o.message()}"
    if ok is None:
        return True, f"exit 0{': ' + o.value if o.value else ''}"
    return ok(o)


def error_or_valid(o: Outcome, ok: Callable[[Outcome], tuple[bool, str]] | None = None) -> tuple[bool, str]:
    """A one-line error, or a valid result (exit 0 and ``ok``)."""
    if o.rc == 0:
        return valid(o, ok)
    return one_line_error(o)
