"""The one quick/full switch of the project, read in one place.

``IFMATCH_MODE`` is parsed strictly: ``quick`` or ``full`` (case-insensitive, surrounding spaces ignored).
**Unset means quick**: a student who opens a notebook gets the minutes-long version, and the hours-long,
paper-scale one runs only on request (``IFMATCH_MODE=full``). Anything else is an error
(:class:`ModeError`, one line: the CLI prints it and exits 2, Jupyter shows it without a traceback), so a
typo never silently runs the wrong version.

The library's own defaults do not shrink because the variable is unset: :func:`explicitly_quick` is true
only for ``IFMATCH_MODE=quick`` (tests and ``make test`` set it), so ``ifmatch preprocess`` keeps the
paper's sample counts for a researcher who never heard of the switch.
"""

from __future__ import annotations

import os

from .errors import InputError

ENV_VAR = "IFMATCH_MODE"
MODES = ("quick", "full")
DEFAULT = "quick"


class ModeError(InputError):
    """A bad ``IFMATCH_MODE`` value. IPython shows its message as one line instead of a traceback."""

    def _render_traceback_(self) -> list[str]:  # IPython's hook for custom error display
        return [f"{type(self).__name__}: {self}"]


def parse_mode(value: str | None, default: str | None = DEFAULT) -> str | None:
    """``"quick"`` or ``"full"`` for a raw environment value.

    Parameters
    ----------
    value : str or None
        The raw value; ``None`` or blank means unset.
    default : str or None
        What unset means (``"quick"``; :func:`explicitly_quick` passes ``None``).

    Raises
    ------
    ModeError
        Any other value.
    """
    if value is None or value.strip() == "":
        return default
    v = value.strip().lower()
    if v not in MODES:
        raise ModeError(f"{ENV_VAR} must be 'quick' or 'full' (unset means quick), got {value!r}")
    return v


def mode() -> str:
    """The active mode, from the environment (unset: ``"quick"``)."""
    return parse_mode(os.environ.get(ENV_VAR))


def is_quick() -> bool:
    """True unless ``IFMATCH_MODE=full``: the notebooks' switch."""
    return mode() == "quick"


def explicitly_quick() -> bool:
    """True only when ``IFMATCH_MODE=quick`` is set: the switch for the library's default sizes."""
    return parse_mode(os.environ.get(ENV_VAR), default=None) == "quick"


def banner() -> str:
    """A line for the top of every notebook, so a quick result is never mistaken for a paper-scale one."""
    if is_quick():
        return ("ifmatch mode: QUICK (shrunken sizes; numbers are not paper-scale. "
                "IFMATCH_MODE=full runs the documented sizes: see the Runtime note)")
    return "ifmatch mode: FULL (documented sizes; see the notebook's runtime note)"
