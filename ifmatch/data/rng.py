"""The one way the data modules turn a ``seed`` argument into a random generator.

Every function that samples takes a ``numpy.random.Generator`` or a non-negative integer seed; ``None``
(fresh entropy) is refused, so that no result depends on an unrecorded draw.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ifmatch.errors import InputError

__all__ = ["check_seed", "as_generator"]


def check_seed(seed: Any, name: str = "seed") -> int:
    """``seed`` as a Python int, if it is a non-negative integer (numpy's seeds must be).

    Raises
    ------
    InputError
        A bool, a float, a string, None or a negative number.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise InputError(f"{name} must be a non-negative integer, got {seed!r}")
    if seed < 0:
        raise InputError(f"{name} must be a non-negative integer, got {int(seed)}")
    return int(seed)


def as_generator(rng: np.random.Generator | int, name: str = "rng") -> np.random.Generator:
    """A ``numpy.random.Generator``: a generator is returned as is, an integer seeds a new one.

    Parameters
    ----------
    rng : numpy.random.Generator or int >= 0
    name : str
        The argument's name in messages.

    Raises
    ------
    InputError
        Anything else, ``None`` and negative seeds included.
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(check_seed(rng, name))
    raise InputError(f"{name} must be a numpy.random.Generator or a non-negative integer seed, "
                     f"got {type(rng).__name__}")
