"""Exceptions that the command line turns into one-line messages (never a traceback)."""


class IfmatchError(Exception):
    """Base class of every error this package raises on purpose."""


class InputError(IfmatchError, ValueError):
    """Bad user input: a missing or unreadable file, empty or non-finite geometry, bad indices, a wrong option."""


class CheckpointError(IfmatchError):
    """A checkpoint that is corrupt, or was made by another config or another version of the package."""


class CacheError(IfmatchError):
    """A cache entry that cannot be read back (it is then rebuilt, not trusted)."""


class DivergenceError(IfmatchError):
    """A training whose loss or weights became NaN/inf (it stops; no such checkpoint is written)."""
