"""Atomic writes and a self-validating on-disk cache of ``.npz`` entries.

Writes go to a temporary file in the destination folder, are flushed and fsynced, then renamed over the
destination with ``os.replace`` (atomic on POSIX and Windows within one file system). An interrupted run
(exception, Ctrl-C, killed process) therefore leaves either the old file or the new one, never half of one;
at worst a hidden temporary file ``.<name>.<pid>-<host>.<random>.tmp``, which is never read and is removed by
the next atomic write into the same folder once its writer is dead (:func:`sweep_stale_tmp`).

A cache entry stores its own key (``cache_key`` array inside the ``.npz``). The key hashes the geometry
(vertex and face bytes) and every parameter that changes the result, including a format version. On load
an entry is trusted only if it reads back completely (zip CRCs checked), has every required array and
carries the expected key; otherwise it is rebuilt with a :class:`CacheWarning`.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import socket
import tempfile
import time
import warnings
import zipfile
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

from ifmatch.data.formats import npy_header, reason
from ifmatch.errors import CacheError, InputError

__all__ = [
    "CacheWarning",
    "KEY_FIELD",
    "atomic_write",
    "sweep_stale_tmp",
    "hold_folder_lock",
    "release_folder_lock",
    "STALE_TMP_AGE_S",
    "atomic_save_npz",
    "geometry_hash",
    "cache_key",
    "load_entry",
    "cached_npz",
]

KEY_FIELD = "cache_key"


class CacheWarning(UserWarning):
    """A cache entry was stale or unreadable and is being rebuilt."""


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


STALE_TMP_AGE_S = 24 * 3600.0
"""A temporary file whose writer cannot be checked (another host, an older name) is stale after this long."""

_HOST_TAG = hashlib.sha1(socket.gethostname().encode()).hexdigest()[:8]
_OURS = re.compile(r"^\..+\.(\d+)-([0-9a-f]{8})\.[A-Za-z0-9_]+\.tmp$")  # .<name>.<pid>-<host>.<random>.tmp
_LEGACY = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$")  # .<name>.<random>.tmp (before the pid was in the name)
_SWEPT: set[str] = set()


def _process_start(pid: int) -> float | None:
    """Start time (seconds since the epoch) of a live process on Linux; None if it cannot be told."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            ticks = int(fh.read().rsplit(b")", 1)[1].split()[19])
        with open("/proc/stat", "rb") as fh:
            btime = next(int(line.split()[1]) for line in fh if line.startswith(b"btime"))
        return btime + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return None


def _writer_alive(pid: int, mtime: float) -> bool:
    """Whether process ``pid`` may still be writing a file last modified at ``mtime`` (pid reuse ruled out)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        pass
    start = _process_start(pid)
    return start is None or start <= mtime + 1.0  # a process started after the file was written is not its writer


def _holder_alive(pid: int, host: str, mtime: float) -> bool:
    if host != socket.gethostname():
        return True  # another machine's process (a shared folder): it cannot be checked from here
    if pid == os.getpid():
        return False  # this process's own lock, left by a call that stopped early: take it again
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            if fh.read().rsplit(b")", 1)[1].split()[0] == b"Z":
                return False  # killed, not yet reaped
    except (OSError, IndexError):
        pass
    return _writer_alive(pid, mtime)


def hold_folder_lock(folder: str | os.PathLike, name: str = "train.lock") -> Path:
    """Claim ``folder`` for this process: ``folder/name`` holds its pid and host while it writes there.

    Raises :class:`~ifmatch.errors.InputError` (one line naming the pid) while a live process holds the lock;
    a lock left by a dead process (killed, crashed) is taken over. Release it with :func:`release_folder_lock`.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    for _ in range(3):
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            try:
                info = json.loads(path.read_text())
                pid, host, mtime = int(info["pid"]), str(info["host"]), path.stat().st_mtime
            except (OSError, ValueError, KeyError, TypeError):
                pid = None  # unreadable or half-written: treated as stale
            if pid is not None and _holder_alive(pid, host, mtime):
                raise InputError(f"{folder} is in use by process {pid} on {host} (lock file {path}); wait for it "
                                 "to finish, stop it, or choose another output folder") from None
            path.unlink(missing_ok=True)
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": time.time()}))
        return path
    raise InputError(f"could not take the lock {path} (another process keeps taking it)")


def release_folder_lock(path: str | os.PathLike | None) -> None:
    """Remove a lock taken by :func:`hold_folder_lock` if this process still holds it."""
    if path is None:
        return
    try:
        if int(json.loads(Path(path).read_text())["pid"]) == os.getpid():
            Path(path).unlink()
    except (OSError, ValueError, KeyError, TypeError):
        pass


def sweep_stale_tmp(folder: str | os.PathLike, *, max_age_s: float = STALE_TMP_AGE_S) -> list[Path]:
    """Remove the temporary files that killed atomic writes left in ``folder``.

    A temporary file named by :func:`atomic_write` carries its writer's pid and host: it is removed when that
    pid is dead on this host (or now belongs to a process started after the file was last written). A live
    writer's file is never touched. Files from another host, or named before the pid was added, are removed
    only when older than ``max_age_s``.

    Returns
    -------
    list of Path
        The files removed.
    """
    removed: list[Path] = []
    now = time.time()
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        name = entry.name
        if not (name.startswith(".") and name.endswith(".tmp")):
            continue
        try:
            if not entry.is_file(follow_symlinks=False):
                continue
            mtime = entry.stat(follow_symlinks=False).st_mtime
            ours = _OURS.match(name)
            if ours and ours.group(2) == _HOST_TAG:
                stale = not _writer_alive(int(ours.group(1)), mtime)
            else:
                stale = bool(ours or _LEGACY.match(name)) and now - mtime > max_age_s
            if stale:
                os.unlink(entry.path)
                removed.append(Path(entry.path))
        except OSError:  # gone meanwhile, or not ours to remove
            continue
    return removed


def atomic_write(path: str | os.PathLike, writer: Callable[[IO[bytes]], Any]) -> Path:
    """Write a file atomically: ``writer(f)`` fills a temporary binary file that then replaces ``path``.

    The first write of this process into a folder also removes the temporary files that killed writers
    left there (:func:`sweep_stale_tmp`).

    Parameters
    ----------
    path : path-like
        Destination; its folder is created if missing.
    writer : callable taking a binary file object
        Writes the content. If it raises, the temporary file is removed, ``path`` is untouched and the
        exception propagates.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = os.path.abspath(path.parent)
    if folder not in _SWEPT:
        _SWEPT.add(folder)
        sweep_stale_tmp(folder)
    prefix = f".{path.name}.{os.getpid()}-{_HOST_TAG}."
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual permissions of a new file
        with os.fdopen(fd, "wb") as f:
            writer(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:  # some file systems / platforms cannot fsync a directory
        pass
    return path


def atomic_save_npz(path: str | os.PathLike, **arrays: Any) -> Path:
    """``numpy.savez`` (uncompressed: float samples barely compress) through :func:`atomic_write`.

    Parameters
    ----------
    path : path-like
        Destination; should end in ``.npz`` (numpy would otherwise not append it here either).
    **arrays
        Name -> array-like (strings become 0-d unicode arrays). Object arrays are refused, so every entry
        loads with ``allow_pickle=False``.
    """
    clean = {}
    for k, a in arrays.items():
        arr = np.asarray(a)
        if arr.dtype == object:
            raise InputError(f"atomic_save_npz: array {k!r} has dtype object, which cannot be loaded safely")
        clean[k] = arr
    return atomic_write(path, lambda f: np.savez(f, **clean))


def geometry_hash(vertices: np.ndarray, faces: np.ndarray | None) -> str:
    """sha256 of the vertex bytes (float64, C order) and face bytes (int64), with their shapes."""
    h = hashlib.sha256()
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    h.update(repr(v.shape).encode())
    h.update(v.tobytes())
    if faces is not None:
        f = np.ascontiguousarray(faces, dtype=np.int64)
        h.update(repr(f.shape).encode())
        h.update(f.tobytes())
    return h.hexdigest()


def cache_key(vertices: np.ndarray, faces: np.ndarray | None, params: Mapping[str, Any]) -> str:
    """The key of a cache entry: geometry hash plus the JSON of ``params`` (sorted keys).

    Parameters
    ----------
    vertices : (V, 3) float array
    faces : (F, 3) int array or None
    params : mapping of JSON-serialisable values
        Everything that changes the cached result (sizes, seed, method, format version ...).

    Returns
    -------
    str
        64 hex digits.
    """
    try:
        p = json.dumps(dict(params), sort_keys=True, separators=(",", ":"))
    except TypeError as exc:
        raise InputError(f"cache_key: parameters must be JSON-serialisable ({exc})") from None
    h = hashlib.sha256()
    h.update(geometry_hash(vertices, faces).encode())
    h.update(p.encode())
    return h.hexdigest()


def _read_npz(path: Path) -> dict:
    """Every array of an ``.npz``; each member's .npy header is checked against its size before it is read."""
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                if not info.filename.endswith(".npy"):
                    raise CacheError(f"{path}: unreadable cache entry (member {info.filename[:40]!r} is not .npy)")
                with zf.open(info) as fh:
                    npy_header(fh, info.file_size, info.filename[:40])
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}  # reads every member: zip CRCs are verified here
    except CacheError:
        raise
    except InputError as exc:  # a member's header does not match its size
        raise CacheError(f"{path}: unreadable cache entry ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - a broken entry is rebuilt whatever numpy or zipfile raised
        raise CacheError(f"{path}: unreadable cache entry ({type(exc).__name__}: {reason(exc)})") from None


def load_entry(path: str | os.PathLike, key: str | None = None, required: Iterable[str] = ()) -> dict:
    """Read a whole ``.npz`` entry and check it.

    Parameters
    ----------
    path : path-like
    key : str or None
        Expected ``cache_key``; None skips the key check (the stored key is still returned).
    required : iterable of str
        Arrays that must be present.

    Returns
    -------
    dict
        Name -> numpy array (0-d unicode arrays become ``str``), including ``cache_key`` when stored.

    Raises
    ------
    CacheError
        Missing, truncated or corrupt file (bad zip, CRC mismatch, unreadable array), missing arrays or a
        stale key.
    """
    path = Path(path)
    if not path.is_file():
        raise CacheError(f"{path}: no cache entry")
    data = _read_npz(path)
    for k, a in list(data.items()):
        if a.ndim == 0 and a.dtype.kind == "U":
            data[k] = str(a)
    missing = [k for k in required if k not in data]
    if missing:
        raise CacheError(f"{path}: cache entry lacks {missing}")
    if key is not None:
        stored = data.get(KEY_FIELD)
        if stored != key:
            raise CacheError(f"{path}: stale cache entry (key {str(stored)[:12]}... != {key[:12]}...)")
    return data


def cached_npz(
    path: str | os.PathLike,
    key: str,
    build: Callable[[], Mapping[str, Any]],
    required: Iterable[str] = (),
    check: Callable[[dict], Any] | None = None,
) -> tuple[dict, bool]:
    """Load the entry at ``path`` if it is valid for ``key``, else build it, save it atomically, return it.

    Parameters
    ----------
    path : path-like
        Entry file (``.npz``).
    key : str
        From :func:`cache_key`; stored in the entry as ``cache_key``.
    build : callable returning a mapping name -> array-like
        Computes the entry (only called on a miss).
    required : iterable of str
        Arrays a valid entry must hold (besides the key).
    check : callable, optional
        Further validation of a loaded entry (e.g. shapes and finite values); raising :class:`CacheError`
        makes it a miss.

    Returns
    -------
    data : dict
        As :func:`load_entry` returns it (on a miss, the built arrays as numpy arrays / str, plus the key).
    hit : bool
        True when the entry was read from disk.
    """
    path = Path(path)
    required = tuple(required)
    if path.exists():
        try:
            data = load_entry(path, key, required)
            if check is not None:
                check(data)
            return data, True
        except CacheError as exc:
            warnings.warn(f"{exc}; rebuilding", CacheWarning, stacklevel=2)
    built = dict(build())
    if KEY_FIELD in built:
        raise InputError(f"cached_npz: the built entry must not contain {KEY_FIELD!r}")
    missing = [k for k in required if k not in built]
    if missing:
        raise CacheError(f"{path}: the builder did not produce {missing}")
    atomic_save_npz(path, **built, **{KEY_FIELD: key})
    out = {k: (v if isinstance(v, str) else np.asarray(v)) for k, v in built.items()}
    out[KEY_FIELD] = key
    return out, False
