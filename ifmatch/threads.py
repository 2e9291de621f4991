"""How many torch threads ifmatch computes with: one policy for inference, evaluation, benches, demo, notebooks.

The default is **one** torch (OpenMP) thread. Measured on the project's 2-core machine (``docs/threads.md``,
``ifmatch match`` on two 13k-vertex bodies with the shipped model): two threads buy little on an idle machine
and collapse as soon as another process holds a core (an OpenMP thread that loses its core stalls the other at
every parallel region's barrier), while one thread degrades only by the share of the core it has to give up.

``IFMATCH_THREADS`` (environment) or ``--threads N`` (``ifmatch --threads N COMMAND``, the benches' and the
notebooks' :func:`configure_threads`) overrides it; ``0`` keeps torch's own default (one thread per core).
Training follows its config instead (``train.num_threads``, 1 in the cpu and quick presets), which is saved with
the checkpoint.
"""

from __future__ import annotations

import os

import torch

from .errors import InputError

ENV_VAR = "IFMATCH_THREADS"
DEFAULT_THREADS = 1


def parse_threads(value: str | int | None) -> int | None:
    """The thread count a raw value asks for.

    Parameters
    ----------
    value : str, int or None
        ``None`` or ``""``: nothing asked (``None`` is returned); a non-negative integer (``0`` = torch's
        default, one thread per core). Anything else is an :class:`~ifmatch.errors.InputError`.
    """
    if value is None or (isinstance(value, str) and value.strip() == ""):
        return None
    if isinstance(value, bool):
        raise InputError(f"{ENV_VAR} / --threads must be a non-negative integer, got {value!r}")
    try:
        n = int(value.strip()) if isinstance(value, str) else int(value)
    except (TypeError, ValueError):
        raise InputError(f"{ENV_VAR} / --threads must be a non-negative integer, got {value!r}") from None
    if n < 0 or (not isinstance(value, str) and n != value):
        raise InputError(f"{ENV_VAR} / --threads must be a non-negative integer, got {value!r}")
    return n


def requested_threads(n: int | None = None) -> int:
    """``n`` if given, else ``IFMATCH_THREADS``, else :data:`DEFAULT_THREADS` (0 means torch's default)."""
    explicit = parse_threads(n)
    if explicit is not None:
        return explicit
    env = parse_threads(os.environ.get(ENV_VAR))
    return DEFAULT_THREADS if env is None else env


def configure_threads(n: int | None = None) -> int:
    """Set torch's intra-op thread count by the policy above and return the count in force.

    Parameters
    ----------
    n : int, optional
        Threads to use (``--threads``); ``None`` reads ``IFMATCH_THREADS``, then the default (1). ``0`` leaves
        torch's default (one per core, or what ``OMP_NUM_THREADS`` said at start-up) in force.

    Returns
    -------
    int
        ``torch.get_num_threads()`` after the call.
    """
    k = requested_threads(n)
    if k > 0:
        torch.set_num_threads(k)
    return int(torch.get_num_threads())
