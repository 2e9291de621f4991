"""Finished pairs on disk: ``OUT/pairs/<variant>/<method>/pair<k>.json``, written atomically as each pair ends.

Each file holds one row of ``results.csv`` and the pair's accuracy-curve counts, under a key that hashes
everything the row depends on: the pair (variant, index, source, target, mode), the method (its name and
:func:`method_signature`: checkpoint and config of a learned matcher), the protocol (geodesic method,
keypoint setting, format version) and every input file (path, size, modification time). A rerun into the
same folder reuses a row only when the key matches, so a changed checkpoint, config or input file is
evaluated again. Failed, skipped and not-applicable rows are not stored (a rerun tries them again).
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..config import to_dict
from ..data.io import atomic_write_bytes
from .plan import Job

__all__ = ["ROW_FORMAT", "method_signature", "RowStore"]

#: Bump when what a stored row means changes (it is part of every key).
ROW_FORMAT = 1


def method_signature(fn: Callable) -> str:
    """What identifies a method's results beyond its name.

    A ``signature`` string attribute wins; a learned matcher (an object with ``checkpoint`` and ``cfg``, e.g.
    :class:`ifmatch.match.Matcher`) is identified by its checkpoint (path, size, modification time), its whole
    config and its dense template size; anything else by its module and qualified name.
    """
    sig = getattr(fn, "signature", None)
    if isinstance(sig, str):
        return sig
    if hasattr(fn, "checkpoint") and hasattr(fn, "cfg"):
        ck = Path(fn.checkpoint)
        st = ck.stat()
        fitter = getattr(fn, "fitter", None)
        dense = getattr(fitter, "dense", None)
        return json.dumps({"checkpoint": str(ck.resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns,
                           "config": to_dict(fn.cfg), "dense": None if dense is None else int(len(dense))},
                          sort_keys=True, default=str)
    f = fn.match if hasattr(fn, "match") and callable(fn.match) else fn
    return f"{getattr(f, '__module__', '')}.{getattr(f, '__qualname__', type(f).__qualname__)}"


def _slug(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._")[:40] or "x"
    return f"{s}-{hashlib.sha1(name.encode()).hexdigest()[:6]}"


def _fingerprint(p: Path) -> list:
    try:
        st = p.stat()
        return [str(p.resolve()), st.st_size, st.st_mtime_ns]
    except OSError:
        return [str(p), None, None]


def _default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


class RowStore:
    """The finished rows of one output folder.

    Parameters
    ----------
    folder : Path
        ``OUT/pairs``.
    protocol : dict
        Settings that change a row (geodesic method, keypoints); part of every key.
    resume : bool
        False: never reuse a stored row (they are overwritten as pairs finish).
    """

    def __init__(self, folder: Path, protocol: dict, *, resume: bool = True):
        self.folder = Path(folder)
        self.protocol = dict(protocol)
        self.resume = resume
        self.n_reused = 0
        self.n_written = 0

    def key(self, job: Job, method: str, signature: str, extra_files: tuple[Path, ...] = ()) -> str:
        """The key of one (pair, method) row."""
        rec = {"format": ROW_FORMAT, "variant": job.variant, "k": job.k, "source": job.src.shape,
               "target": job.target, "mode": job.mode, "method": method, "signature": signature,
               "protocol": self.protocol, "files": [_fingerprint(p) for p in job.files + extra_files]}
        return hashlib.sha256(json.dumps(rec, sort_keys=True, default=str).encode()).hexdigest()[:32]

    def path(self, job: Job, method: str) -> Path:
        return self.folder / _slug(job.variant) / _slug(method) / f"pair{job.k:05d}.json"

    def get(self, job: Job, method: str, key: str) -> tuple[dict, tuple | None] | None:
        """The stored (row, curve) of this pair and method if its key matches, else None."""
        if not self.resume:
            return None
        p = self.path(job, method)
        try:
            rec = json.loads(p.read_text())
            if rec.get("key") != key or not isinstance(rec.get("row"), dict):
                return None
            c = rec.get("curve")
            curve = None if c is None else (np.asarray(c["counts"], dtype=np.int64), int(c["n"]), float(c["sum"]))
        except (OSError, ValueError, KeyError, TypeError):
            return None
        self.n_reused += 1
        return rec["row"], curve

    def put(self, job: Job, method: str, key: str, row: dict, curve: tuple | None) -> None:
        """Store a finished row (atomically)."""
        c = None if curve is None else {"counts": curve[0].tolist(), "n": curve[1], "sum": curve[2]}
        data = json.dumps({"format": ROW_FORMAT, "key": key, "row": row, "curve": c}, default=_default)
        atomic_write_bytes(self.path(job, method), data.encode())
        self.n_written += 1
