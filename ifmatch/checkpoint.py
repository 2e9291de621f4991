"""Checkpoints: saving, loading, exporting, converting and describing a trained model, safely.

A checkpoint (``last.pt`` of a run, the shipped ``ifmatch/assets/model_cpu.pt``) is one ``torch.save`` file
that holds **only tensors and plain Python values** (dict, list, tuple, str, int, float, bool, None), so it
is read with ``torch.load(..., weights_only=True)``: loading it cannot run code. Format
:data:`CHECKPOINT_FORMAT` (2)::

    format            2 (the format number; the package version is informational)
    ifmatch_version   str, the package version that wrote it
    config            dict, ``config.to_dict`` of the run (fields missing from an old file take their defaults)
    config_hash       str;  n_shapes int (rows of the latent table);  step int (optimiser steps done)
    train_names       list of str or None;  data_fingerprint str or None (``TrainingSet.fingerprint``)
    model             {name: tensor}, the model's ``state_dict``
    template          {name: tensor} (:class:`Template`) or None
    resume            None (an exported model) or {"optimizer": Adam state_dict, "torch_rng": uint8 tensor,
                      "cuda_rng": [uint8 tensors]}: what ``train --resume`` needs to continue bit for bit
    provenance        dict of plain values (command, machine, ...), shown by :func:`describe_checkpoint`
    sha256            hex digest of every tensor's bytes and of every other value (:func:`state_digest`)

On load (:func:`read_checkpoint`) the file is refused with one line (:class:`~ifmatch.errors.CheckpointError`)
when it is missing, truncated or corrupt, holds anything but tensors and plain values (a pickle with code, a
format-1 file, which stored numpy arrays), has another format number, has the wrong types, fails its
checksum (flipped bytes), holds NaN/inf weights, or stores an invalid template. A format-1 checkpoint that
the user trusts is converted once with ``python data_scripts/export_model.py --convert OLD NEW
--trust-pickle`` (:func:`convert_checkpoint`, the only place that ever unpickles code, and only when asked).
"""

from __future__ import annotations

import hashlib
import json
import math
import pickle
import pickletools
import zipfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from torch import nn

from . import __version__, paths
from .config import Config, apply_overrides, config_hash, from_dict, to_dict
from .data.cache import atomic_write
from .errors import CheckpointError, DivergenceError, InputError
from .model import IFMatchModel, count_parameters

__all__ = [
    "CHECKPOINT_FORMAT", "CONVERT_HINT", "MIN_TEMPLATE_VERTICES", "TEST_TIME_MODEL_FIELDS", "Template",
    "atomic_torch_save", "save_checkpoint", "read_checkpoint", "export_checkpoint", "convert_checkpoint",
    "describe_checkpoint", "load_model", "restore_training_state", "default_checkpoint", "template_of",
    "config_of", "state_digest", "parse_device",
    "apply_inference_overrides",
]

CHECKPOINT_FORMAT = 2
CONVERT_HINT = "python data_scripts/export_model.py --convert OLD NEW --trust-pickle"
# fewer template vertices than this cannot carry a dense map (10 vertices gave a constant map)
MIN_TEMPLATE_VERTICES = 100
# model fields that act on a loaded model at test time (everything else is fixed by the weights)
TEST_TIME_MODEL_FIELDS = ("test_time_dropout",)


# ----------------------------------------------------------------------------------------------------------
# the template stored with a model
# ----------------------------------------------------------------------------------------------------------
_FLOAT, _INT = ("float32", "float64"), ("int32", "int64")


@dataclass(frozen=True, eq=False)
class Template:
    """The preprocessed template stored with a model (normalised frame), validated on construction.

    Attributes
    ----------
    vertices : (V, 3) float32/float64, V >= :data:`MIN_TEMPLATE_VERTICES`
    faces : (F, 3) int64, indices into ``vertices``
    surface_points, surface_normals : (Ns, 3) float, samples on the faces and their unit normals
    surface_face_ids : (Ns,) int64, the face of each sample; surface_barycentric : (Ns, 3) float, its
        barycentric coordinates (from preprocessing: ``surface_points`` is them applied to the face's corners;
        not checked, as synthetic training sets need not be so)
    volume_points : (Nv, 3) float; volume_sdf : (Nv,) float, signed distances at those points

    Raises :class:`~ifmatch.errors.InputError` (one line naming the array) on a wrong shape or dtype, a
    NaN/inf, a face or face-id index out of range, too few vertices, coordinates that are not barycentric or
    normals that are not unit vectors. Reads like a dict (``template["vertices"]``) for the code that takes
    the preprocessed template as a dict.
    """

    vertices: np.ndarray
    faces: np.ndarray
    surface_points: np.ndarray
    surface_normals: np.ndarray
    surface_face_ids: np.ndarray
    surface_barycentric: np.ndarray
    volume_points: np.ndarray
    volume_sdf: np.ndarray

    def __post_init__(self) -> None:
        for f in fields(self):
            a = getattr(self, f.name)
            if isinstance(a, torch.Tensor):
                a = a.detach().cpu().numpy()
            a = np.asarray(a)
            kinds = _INT if f.name in ("faces", "surface_face_ids") else _FLOAT
            if a.dtype.name not in kinds:
                raise InputError(f"template {f.name} must be {' or '.join(kinds)}, got {a.dtype.name}")
            if kinds is _INT:
                a = a.astype(np.int64, copy=False)
            elif not np.isfinite(a).all():
                raise InputError(f"template {f.name} holds NaN or inf values")
            object.__setattr__(self, f.name, a)
        self._check_shapes()
        self._check_consistency()

    def _check_shapes(self) -> None:
        def want(name: str, shape: tuple) -> None:
            a = getattr(self, name)
            if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
                got = "x".join(map(str, a.shape)) or "a scalar"
                want_text = ", ".join("N" if s is None else str(s) for s in shape)
                raise InputError(f"template {name} must have shape ({want_text}), got {got}")

        for name in ("vertices", "faces", "surface_points", "volume_points"):
            want(name, (None, 3))
        ns, nv = len(self.surface_points), len(self.volume_points)
        for name in ("surface_normals", "surface_barycentric"):
            want(name, (ns, 3))
        want("surface_face_ids", (ns,))
        want("volume_sdf", (nv,))
        if len(self.vertices) < MIN_TEMPLATE_VERTICES:
            raise InputError(f"template has {len(self.vertices)} vertices; a dense map needs at least "
                             f"{MIN_TEMPLATE_VERTICES}")
        if len(self.faces) == 0 or ns == 0 or nv == 0:
            raise InputError(f"template has {len(self.faces)} faces, {ns} surface and {nv} volume samples; "
                             "each must be at least 1")

    def _check_consistency(self) -> None:
        v, f = self.vertices, self.faces
        if f.min() < 0 or f.max() >= len(v):
            raise InputError(f"template faces index vertices {f.min()}..{f.max()}, outside 0..{len(v) - 1}")
        fid = self.surface_face_ids
        if fid.min() < 0 or fid.max() >= len(f):
            raise InputError(f"template surface_face_ids run {fid.min()}..{fid.max()}, outside 0..{len(f) - 1}")
        b = self.surface_barycentric.astype(np.float64)
        if b.min() < -1e-4 or b.max() > 1 + 1e-4 or np.abs(b.sum(axis=1) - 1).max() > 1e-4:
            raise InputError("template surface_barycentric are not barycentric coordinates (each in [0, 1], "
                             "summing to 1)")
        if np.abs(np.linalg.norm(self.surface_normals.astype(np.float64), axis=1) - 1).max() > 1e-3:
            raise InputError("template surface_normals are not unit vectors")

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, Any]) -> "Template":
        """The template from a mapping holding (at least) its eight arrays, e.g. ``sampling.preprocess_mesh``'s."""
        if not isinstance(arrays, Mapping):
            raise InputError(f"a template must be a mapping of arrays, got {type(arrays).__name__}")
        missing = [f.name for f in fields(cls) if f.name not in arrays]
        if missing:
            raise InputError(f"template is missing {missing}")
        return cls(**{f.name: arrays[f.name] for f in fields(cls)})

    def keys(self) -> list[str]:
        return [f.name for f in fields(self)]

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self.keys():
            raise KeyError(key)
        return getattr(self, key)

    def __contains__(self, key: object) -> bool:
        return key in self.keys()

    def arrays(self) -> dict[str, np.ndarray]:
        """The eight arrays as a dict (numpy, dtypes as stored)."""
        return {k: getattr(self, k) for k in self.keys()}

    def tensors(self) -> dict[str, torch.Tensor]:
        """The eight arrays as CPU tensors (what a checkpoint stores; same bytes)."""
        return {k: torch.from_numpy(np.ascontiguousarray(a).copy()) for k, a in self.arrays().items()}


# ----------------------------------------------------------------------------------------------------------
# writing
# ----------------------------------------------------------------------------------------------------------
def atomic_torch_save(obj: Any, path: Path) -> None:
    """Write ``obj`` to ``path`` so that a kill at any moment leaves either the old file or the new one."""
    atomic_write(path, lambda fh: torch.save(obj, fh))


def state_digest(state: Mapping[str, Any]) -> str:
    """SHA-256 of a checkpoint dict: each tensor's path, dtype, shape and bytes, then every other value.

    The ``sha256`` entry itself is left out. Keys are visited in sorted order, so the digest does not depend on
    insertion order; a flipped bit in any tensor or value changes it.
    """
    h = hashlib.sha256()

    def walk(obj: Any, path: str) -> Any:
        if isinstance(obj, torch.Tensor):
            t = obj.detach().cpu().contiguous().reshape(-1)
            h.update(f"{path}|{t.dtype}|{tuple(obj.shape)}\n".encode())
            h.update(memoryview(t.view(torch.uint8).numpy()))
            return "<tensor>"
        if isinstance(obj, Mapping):
            items = sorted(obj.items(), key=lambda kv: f"{type(kv[0]).__name__}:{kv[0]}")
            return [[f"{type(k).__name__}:{k}", walk(v, f"{path}/{k}")] for k, v in items]
        if isinstance(obj, (list, tuple)):
            return [type(obj).__name__, [walk(v, f"{path}/{i}") for i, v in enumerate(obj)]]
        if obj is None or isinstance(obj, (str, bool, int, float)):
            return [type(obj).__name__, obj]
        return [type(obj).__name__, repr(obj)]  # nothing ifmatch writes; a crafted file still gets a digest

    skeleton = walk({k: v for k, v in state.items() if k != "sha256"}, "")
    h.update(json.dumps(skeleton, sort_keys=False, allow_nan=True).encode())
    return h.hexdigest()


def _check_plain(obj: Any, what: str) -> None:
    """``obj`` holds only plain values (what ``weights_only`` loading accepts besides tensors)."""
    if obj is None or isinstance(obj, (str, bool, int, float)):
        return
    if isinstance(obj, (list, tuple)):
        for v in obj:
            _check_plain(v, what)
        return
    if isinstance(obj, dict):
        for k, v in obj.items():
            if not isinstance(k, str):
                raise InputError(f"{what} keys must be strings, got {k!r}")
            _check_plain(v, what)
        return
    raise InputError(f"{what} may hold only plain values (str, int, float, bool, None, lists, dicts), got "
                     f"{type(obj).__name__}")


def _finite_or_raise(model_state: Mapping[str, torch.Tensor], what: str) -> None:
    bad = [k for k, v in model_state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise DivergenceError(f"{what}: {len(bad)} weight tensor(s) hold NaN or inf (first: {bad[0]})")


def save_checkpoint(path: Path, model: nn.Module, optimizer, cfg: Config, step: int, data=None, *,
                    provenance: dict | None = None) -> None:
    """Write a format-2 checkpoint of ``model`` atomically (see the module docstring for the layout).

    Parameters
    ----------
    path : destination (``RUN/last.pt``)
    model : the IFMatchModel; optimizer : its optimiser (its state and the torch RNG state are stored for
        ``--resume``) or None (an exported model)
    cfg : the run's Config; step : optimiser steps done
    data : the TrainingSet (names, fingerprint and its template are stored) or None
    provenance : plain values describing where the model came from

    Raises
    ------
    DivergenceError
        the weights hold NaN/inf: nothing is written, an existing file at ``path`` stays as it was.
    """
    weights = model.state_dict()
    _finite_or_raise(weights, f"not writing {path} at step {step}")
    provenance = dict(provenance or {})
    _check_plain(provenance, "provenance")
    resume = None
    if optimizer is not None:
        resume = {"optimizer": optimizer.state_dict(), "torch_rng": torch.get_rng_state()}
        if torch.cuda.is_available() and torch.cuda.is_initialized():
            resume["cuda_rng"] = torch.cuda.get_rng_state_all()
    template = Template.from_arrays(data.template).tensors() if data is not None else None
    state = {
        "format": CHECKPOINT_FORMAT,
        "ifmatch_version": __version__,
        "config": to_dict(cfg),
        "config_hash": config_hash(cfg),
        "n_shapes": int(model.latents.num_embeddings),
        "step": int(step),
        "train_names": list(data.names) if data is not None else None,
        "data_fingerprint": data.fingerprint() if data is not None else None,
        "model": {k: v.detach().cpu() for k, v in weights.items()},
        "template": template,
        "resume": resume,
        "provenance": provenance,
    }
    state["sha256"] = state_digest(state)
    atomic_torch_save(state, Path(path))


# ----------------------------------------------------------------------------------------------------------
# reading
# ----------------------------------------------------------------------------------------------------------
_SCHEMA: dict[str, tuple[type, ...]] = {
    "ifmatch_version": (str,), "config": (dict,), "config_hash": (str,), "n_shapes": (int,), "step": (int,),
    "train_names": (list, type(None)), "data_fingerprint": (str, type(None)), "model": (dict,),
    "template": (dict, type(None)), "resume": (dict, type(None)), "provenance": (dict,), "sha256": (str,),
}


def _torch_load(path: Path, *, weights_only: bool = True) -> tuple[Any, bool]:
    """``torch.load`` on the CPU. Returns ``(obj, True)``, or ``(None, False)`` when a ``weights_only`` load
    refused the file for holding Python objects besides tensors; every other failure is one CheckpointError."""
    try:
        return torch.load(path, map_location="cpu", weights_only=weights_only), True
    except pickle.UnpicklingError as exc:
        if weights_only and "weights" in str(exc).lower() and "only" in str(exc).lower():
            return None, False
        raise CheckpointError(f"checkpoint {path} is unreadable or corrupt (UnpicklingError)") from None
    except MemoryError:
        raise CheckpointError(f"checkpoint {path} is corrupt (it declares more data than fits in memory)") from None
    except Exception as exc:  # torch raises many kinds for truncated or damaged files
        raise CheckpointError(f"checkpoint {path} is unreadable or corrupt ({type(exc).__name__})") from None


# what the pickle of a format-1 checkpoint refers to: torch tensors, numpy arrays, an OrderedDict
_FORMAT1_GLOBALS = ("torch", "torch._utils", "numpy", "numpy.core.multiarray", "numpy._core.multiarray",
                    "collections", "_codecs")


def _pickle_globals(path: Path) -> set[str] | None:
    """The ``module name`` globals a pickled file refers to, read without unpickling (None if unreadable)."""
    try:
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as z:
                data = z.read(next(n for n in z.namelist() if n.endswith("data.pkl")))
        else:
            data = Path(path).read_bytes()
        return {str(arg) for op, arg, _ in pickletools.genops(data) if op.name in ("GLOBAL", "INST")}
    except Exception:  # damaged beyond reading: the caller says so
        return None


def _safe_load(path: Path) -> Any:
    """The file's contents through a ``weights_only`` load; a file holding anything else is refused."""
    state, ok = _torch_load(path)
    if ok:
        return state
    names = _pickle_globals(path)
    if names and any(n.startswith("numpy") for n in names) and all(n.split(" ")[0] in _FORMAT1_GLOBALS for n in names):
        raise CheckpointError(f"{path} is an old (format-1) ifmatch checkpoint, which pickles numpy arrays, so it "
                              f"was not loaded; if you trust where it came from, convert it once with: {CONVERT_HINT}")
    other = sorted(n for n in names or () if n.split(" ")[0] not in _FORMAT1_GLOBALS)
    what = f"(e.g. {other[0].replace(' ', '.')})" if other else "(or is damaged)"
    raise CheckpointError(f"{path} holds Python objects besides tensors {what}; it was not loaded, as loading "
                          "it could run code: use checkpoints written by ifmatch")


def _check_structure(state: Any, path: Path) -> None:
    if not isinstance(state, dict) or "format" not in state or "config" not in state:
        raise CheckpointError(f"{path} is not an ifmatch checkpoint (format {CHECKPOINT_FORMAT})")
    fmt = state["format"]
    if not isinstance(fmt, int) or isinstance(fmt, bool):
        raise CheckpointError(f"{path} is not an ifmatch checkpoint (its format is {fmt!r})")
    if fmt > CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} has checkpoint format {fmt}, newer than this ifmatch {__version__} reads "
                              f"({CHECKPOINT_FORMAT}); upgrade ifmatch")
    if fmt < CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} has the old checkpoint format {fmt}; convert it once with: {CONVERT_HINT}")
    for key, types in _SCHEMA.items():
        if key not in state:
            raise CheckpointError(f"{path} is damaged: it has no {key!r} entry")
        v = state[key]
        if not isinstance(v, types) or (types == (int,) and isinstance(v, bool)):
            raise CheckpointError(f"{path} is damaged: {key!r} is a {type(v).__name__}")
    for key in ("model", "template"):
        for k, v in (state[key] or {}).items():
            if not isinstance(k, str) or not isinstance(v, torch.Tensor):
                raise CheckpointError(f"{path} is damaged: {key} entry {k!r} is not a tensor")
    if not state["model"]:
        raise CheckpointError(f"{path} is damaged: it holds no weights")
    if state["n_shapes"] <= 0 or state["step"] < 0:
        raise CheckpointError(f"{path} is damaged: n_shapes {state['n_shapes']}, step {state['step']}")


def read_checkpoint(path: Path) -> dict:
    """Load and verify a checkpoint (see the module docstring); never runs code from the file.

    Returns
    -------
    dict
        the stored entries, with ``template`` as a :class:`Template` (or None).

    Raises
    ------
    CheckpointError
        one line for a missing, corrupt, unsafe, old-format, damaged, NaN or invalid-template file.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    state = _safe_load(path)
    _check_structure(state, path)
    if state_digest(state) != state["sha256"]:
        raise CheckpointError(f"checkpoint {path} is corrupt: its contents do not match their sha256 checksum "
                              "(damaged bytes); restore it from a good copy")
    try:
        _finite_or_raise(state["model"], str(path))
    except DivergenceError as exc:
        raise CheckpointError(f"{exc}; it cannot be used (retrain, or resume from an earlier copy)") from None
    if state["template"] is not None:
        try:
            state["template"] = Template.from_arrays(state["template"])
        except InputError as exc:
            raise CheckpointError(f"{path}: the stored template is invalid: {exc}") from None
    return state


def template_of(state: Mapping[str, Any]) -> Template:
    """The :class:`Template` stored in a checkpoint read by :func:`read_checkpoint`."""
    tpl = state.get("template")
    if tpl is None:
        raise CheckpointError("checkpoint has no template stored with it (train it with `ifmatch train`)")
    return tpl if isinstance(tpl, Template) else Template.from_arrays(tpl)


def config_of(state: Mapping[str, Any], path: Path | str = "checkpoint") -> Config:
    """The Config stored in a checkpoint (missing fields take their defaults; unknown ones are refused)."""
    try:
        return from_dict(state["config"])
    except InputError as exc:
        raise CheckpointError(f"{path}: the config stored in it is invalid: {exc}") from None


def parse_device(device: str | torch.device) -> torch.device:
    """A torch device the process can use, or one :class:`~ifmatch.errors.InputError` line saying why not."""
    text = str(device).strip()
    try:
        dev = torch.device(text)
    except (RuntimeError, ValueError, TypeError):
        raise InputError(f"unknown device {text!r}: use cpu, cuda or cuda:N") from None
    if dev.type == "cpu":
        return dev
    if dev.type != "cuda":
        raise InputError(f"device {text!r} is not supported: use cpu, cuda or cuda:N")
    if not torch.cuda.is_available():
        build = "a CPU-only build" if torch.version.cuda is None else f"built for CUDA {torch.version.cuda}"
        raise InputError(f"device {text!r}: CUDA is not available (torch {torch.__version__}, {build}, or no "
                         "GPU visible); use --device cpu")
    if dev.index is not None and dev.index >= torch.cuda.device_count():
        raise InputError(f"device {text!r}: only {torch.cuda.device_count()} CUDA device(s) visible")
    return dev


def load_model(path: Path, *, device: str | torch.device = "cpu"):
    """Rebuild the model of a checkpoint. Returns ``(model, cfg, state)``; the model is in eval mode.

    The config's parameter count is checked against the stored tensors first, so a config that does not fit
    its weights (say a latent size of 10^9) is refused before any memory is allocated for it.
    """
    dev = parse_device(device)
    path = Path(path)
    state = read_checkpoint(path)
    cfg = config_of(state, path)
    expected = count_parameters(cfg.model, state["n_shapes"])["total"]
    stored = sum(int(v.numel()) for v in state["model"].values())
    if expected != stored:
        raise CheckpointError(f"{path}: weights do not fit the config stored with them ({stored:,d} values "
                              f"stored, the config needs {expected:,d})")
    model = IFMatchModel(cfg.model, state["n_shapes"])
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: weights do not fit the config stored with them "
                              f"({str(exc).splitlines()[0]})") from None
    model.to(dev).eval()
    return model, cfg, state


def restore_training_state(path: Path, state: Mapping[str, Any], model: nn.Module, optimizer) -> int:
    """Put a read checkpoint's weights, optimiser state and RNG state back for ``train --resume``.

    Returns the step to continue from. An exported model (no resume state) or a resume state that does not
    fit the optimiser is one CheckpointError line.
    """
    resume = state.get("resume")
    if not isinstance(resume, Mapping) or "optimizer" not in resume:
        raise CheckpointError(f"{path} holds no optimiser state (an exported model); it cannot be resumed, only "
                              "used for matching")
    try:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(resume["optimizer"])
        rng = resume.get("torch_rng")
        if isinstance(rng, torch.Tensor):  # a converted format-1 file has none: dropout draws then differ
            torch.set_rng_state(rng)
        cuda_rng = resume.get("cuda_rng")
        if cuda_rng and torch.cuda.is_available() and len(cuda_rng) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all(cuda_rng)
    except (RuntimeError, ValueError, KeyError, TypeError, IndexError) as exc:
        msg = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise CheckpointError(f"{path}: its training state does not fit this run ({msg})") from None
    return int(state["step"])


def default_checkpoint() -> Path:
    """The checkpoint that ships with the package (see README, "The shipped model")."""
    p = paths.ASSETS_DIR / "model_cpu.pt"  # looked up at call time (tests point it elsewhere)
    if not p.exists():
        raise InputError(f"no shipped model at {p}; pass --checkpoint (train one with `ifmatch train`)")
    return p


def apply_inference_overrides(cfg: Config, overrides: list[str] | tuple[str, ...]) -> Config:
    """``config.apply_overrides`` restricted to what acts on a loaded model: ``infer.*`` and
    :data:`TEST_TIME_MODEL_FIELDS`. Anything else (``model.latent_dim``, ``loss.surf``, ...) is fixed by the
    weights or only acts in training: one InputError line naming the key."""
    if isinstance(overrides, str):
        raise InputError("overrides must be a list of 'section.key=value' strings, not one string")
    allowed = [f"model.{k}" for k in TEST_TIME_MODEL_FIELDS]
    for item in overrides:
        key = item.split("=", 1)[0].strip() if isinstance(item, str) else item
        if isinstance(key, str) and (key.startswith("infer.") or key in allowed):
            continue
        raise InputError(f"override {key!r} does not act on a trained model (only infer.* and "
                         f"{', '.join(allowed)} do at test time); train a model with it instead")
    return apply_overrides(cfg, list(overrides))


# ----------------------------------------------------------------------------------------------------------
# exporting, converting, describing
# ----------------------------------------------------------------------------------------------------------
def _rewrite(state: dict, dst: Path) -> Path:
    """Write a (modified) read state back in format 2, with a fresh checksum."""
    out = dict(state)
    if isinstance(out.get("template"), Template):
        out["template"] = out["template"].tensors()
    out["format"] = CHECKPOINT_FORMAT
    out["sha256"] = state_digest(out)
    atomic_torch_save(out, Path(dst))
    return Path(dst)


def export_checkpoint(src: Path, dst: Path, *, provenance: dict | None = None) -> Path:
    """Write a shippable copy of a training checkpoint: no resume state, plus a provenance record.

    ``provenance`` (command, seed, wall time, machine, ...) is merged into the stored one and shown by
    :func:`describe_checkpoint`. The copy loads with :func:`load_model` like the original.
    """
    state = read_checkpoint(src)
    prov = dict(state["provenance"])
    prov.update(provenance or {})
    prov.setdefault("exported_from_step", int(state["step"]))
    _check_plain(prov, "provenance")
    state.update(resume=None, provenance=prov)
    return _rewrite(state, dst)


def convert_checkpoint(src: Path, dst: Path, *, trust_pickle: bool = False) -> Path:
    """Rewrite a format-1 checkpoint (numpy arrays in a pickle) in format 2, same weights and template.

    Loading format 1 needs ``torch.load(weights_only=False)``, which runs whatever code the file holds, so it
    happens only with ``trust_pickle=True`` (``--trust-pickle``). The provenance is kept and records the
    conversion; the optimiser state (if any) is kept for ``--resume`` (no RNG state: format 1 had none).
    """
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise CheckpointError(f"checkpoint not found: {src}")
    old, safe = _torch_load(src)
    if safe and isinstance(old, dict) and old.get("format") == CHECKPOINT_FORMAT:
        raise InputError(f"{src} is already in checkpoint format {CHECKPOINT_FORMAT}; nothing to convert")
    if not safe:
        if not trust_pickle:
            raise InputError(f"{src} must be unpickled to be converted, which runs any code it holds; pass "
                             "--trust-pickle (trust_pickle=True) only for a file whose origin you trust")
        old, _ = _torch_load(src, weights_only=False)
    if not isinstance(old, dict) or old.get("format") != 1 or "model" not in old or "config" not in old:
        raise CheckpointError(f"{src} is not a format-1 ifmatch checkpoint")
    extra = dict(old.get("extra") or {})
    prov = {k: _plain(v) for k, v in dict(extra.get("provenance") or {}).items()}
    prov["converted_from"] = {"format": 1, "file": src.name, "ifmatch_version": str(old.get("ifmatch_version")),
                              "sha256_of_file": hashlib.sha256(src.read_bytes()).hexdigest()}
    template = Template.from_arrays(extra["template"]).tensors() if extra.get("template") is not None else None
    opt = old.get("optimizer")
    model = {k: v.detach().cpu() for k, v in old["model"].items()}
    _finite_or_raise(model, f"not converting {src}")
    state = {
        "format": CHECKPOINT_FORMAT, "ifmatch_version": __version__, "config": _plain(old["config"]),
        "config_hash": str(old.get("config_hash", "")), "n_shapes": int(old["n_shapes"]), "step": int(old["step"]),
        "train_names": [str(n) for n in old["train_names"]] if old.get("train_names") is not None else None,
        "data_fingerprint": old.get("data_fingerprint"), "model": model, "template": template,
        "resume": {"optimizer": opt} if opt is not None else None, "provenance": prov,
    }
    _rewrite(state, dst)
    read_checkpoint(dst)  # what was written reads back safely
    return dst


def _plain(v: Any) -> Any:
    """numpy scalars and arrays inside an old provenance/config as plain values."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v


def describe_checkpoint(path: Path) -> dict:
    """Step, config name, parameter count, format and provenance of a checkpoint (for READMEs and `--help`)."""
    state = read_checkpoint(path)
    n = sum(int(v.numel()) for v in state["model"].values())
    return {"step": int(state["step"]), "config": state["config"].get("name"), "parameters": n,
            "n_training_shapes": int(state["n_shapes"]), "format": int(state["format"]),
            "written_by": state["ifmatch_version"], "sha256": state["sha256"],
            "provenance": state["provenance"]}
