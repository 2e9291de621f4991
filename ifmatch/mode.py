"""The one quick/full switch of the project, read in one place.

``IFMATCH_MODE`` is parsed strictly: ``quick`` or ``full`` (case-insensitive, surrounding spaces ignored).
Unset means ``full``. Anything else is an error, so a typo never silently runs the paper-scale version
(or the other way round). Tests and ``make test`` set ``IFMATCH_MODE=quick``.
"""

from __future__ import annotations

import os

from .errors import InputError

ENV_VAR = "IFMATCH_MODE"
MODES = ("quick", "full")


def parse_mode(value: str | None) -> str:
    """Return ``"quick"`` or ``"full"`` for a raw environment value; ``None`` or empty means ``"full"``."""
    if value is None or value.strip() == "":
        return "full"
    v = value.strip().lower()
    if v not in MODES:
        raise InputError(f"{ENV_VAR} must be one of {MODES}, got {value!r}")
    return v


def mode() -> str:
    """The active mode, from the environment."""
    return parse_mode(os.environ.get(ENV_VAR))


def is_quick() -> bool:
    """True when running the shrunken version (tests, CI, notebooks under nbval)."""
    return mode() == "quick"


def banner() -> str:
    """A line for the top of every notebook, so a quick result is never mistaken for a paper-scale one."""
    m = mode()
    if m == "quick":
        return "ifmatch mode: QUICK (shrunken sizes for tests/CI; numbers are not paper-scale)"
    return "ifmatch mode: FULL (documented sizes; see the notebook's runtime note)"
