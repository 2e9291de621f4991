"""Trainings the studies share: each configuration trained once into its own folder, resumably.

:func:`train_or_reuse` trains a config into a run folder unless a finished run of the same config is there
(``done.json`` names its config hash), and resumes a killed one; :class:`TrainingSets` loads each training
set once per (data folder, data section, seed, limit). :data:`SURFACE_ONLY_OVERRIDES` is the training of the
surface-only template baseline, which the ablations (w/o field regularisers) and the training-size sweep share.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable, Sequence

from ..config import config_hash
from ..data.io import atomic_write_bytes
from ..errors import InputError
from ..eval.benchmark import load_benchmark
from ..train import load_training_set, train

__all__ = ["CANONICAL", "SURFACE_ONLY_OVERRIDES", "DONE_FILE", "read_split", "check_benchmark", "train_or_reuse",
           "TrainingSets"]

#: The studies score the package's own benchmarks, whose files are in the canonical frame (Y up, facing +Z):
#: their fits skip the orientation search that ``ifmatch match`` / ``evaluate`` run by default, so the studies'
#: tables stay those of the method itself (and reproduce the numbers measured before the search existed).
CANONICAL = "infer.orient=canonical"

#: The model trained without the field regularisers (no SDR, smoothness or volume): the surface-only,
#: 3D-CODED-like template baseline (same as ``ifmatch evaluate --methods surface_only``).
SURFACE_ONLY_OVERRIDES: tuple[str, ...] = ("loss.sdr=0", "loss.smooth=0", "loss.vol=0")
#: Written into a run folder when its training has finished.
DONE_FILE = "done.json"
#: the config sections a training reads: a finished run is reused whatever the inference settings (which a study
#: may add or change after the training)
TRAINING_SECTIONS = ("data", "model", "loss", "train")


def read_split(data_dir: str | os.PathLike) -> dict:
    """``split.json`` of a humans folder (``ifmatch data humans``); InputError when it is not one."""
    split = Path(data_dir) / "split.json"
    if not split.is_file():
        raise InputError(f"{data_dir} is not a data folder made by `ifmatch data humans` (no split.json)")
    try:
        return json.loads(split.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{split}: not valid JSON ({exc})") from None


def check_benchmark(bench_dir: str | os.PathLike, variants: Sequence[str]) -> None:
    """InputError unless ``bench_dir`` is a benchmark (``variants.json``) holding every one of ``variants``:
    checked before a study's first training, not after it."""
    _, by_variant = load_benchmark(bench_dir)
    missing = [v for v in variants if v not in by_variant]
    if missing:
        raise InputError(f"variants {missing} not in {Path(bench_dir) / 'variants.json'} "
                         f"(has {', '.join(by_variant)})")


def train_or_reuse(cfg, data_loader: Callable[[], Any], run_dir: str | os.PathLike, *, progress: bool = True,
                   device: str = "cpu") -> dict:
    """Train ``cfg`` into ``run_dir`` unless a finished run of the same config is there.

    A run is finished when ``run_dir/done.json`` (written here after :func:`ifmatch.train.train` returns)
    names the same hash of the training sections (:data:`TRAINING_SECTIONS`; a file written before that hash
    existed: of the whole config) and ``last.pt`` exists. A ``last.pt`` without it (a killed run) is resumed.
    ``data_loader`` is called only when training is needed (preprocessing is cached on disk anyway).

    Returns
    -------
    dict: ``checkpoint`` (Path), ``reused`` (bool), ``summary`` (train's summary or the stored one)
    """
    run_dir = Path(run_dir)
    ckpt = run_dir / "last.pt"
    done = run_dir / DONE_FILE
    h, th = config_hash(cfg), config_hash(cfg, TRAINING_SECTIONS)
    if done.is_file() and ckpt.is_file():
        try:
            info = json.loads(done.read_text())
        except json.JSONDecodeError:
            info = {}
        # the sections training reads; a done file from before "training_hash" existed matches on the whole config
        if info.get("training_hash", None) == th or info.get("config_hash") == h:
            return {"checkpoint": ckpt, "reused": True, "summary": info.get("summary", {})}
    summary = train(cfg, data_loader(), run_dir, resume=ckpt.is_file(), progress=progress, device=device)
    keep = {k: v for k, v in summary.items() if k in ("steps", "seconds", "stopped", "last")}
    atomic_write_bytes(done, json.dumps({"config_hash": h, "training_hash": th, "summary": keep}, indent=1).encode())
    return {"checkpoint": ckpt, "reused": False, "summary": keep}


class TrainingSets:
    """Training sets loaded once per (data folder, data section, seed, limit)."""

    def __init__(self, data_dir: Path, progress: bool):
        self.data_dir, self.progress, self.sets = Path(data_dir), progress, {}

    def loader(self, cfg, limit: int | None = None) -> Callable[[], Any]:
        """A callable that returns ``cfg``'s training set (the first ``limit`` bodies), loaded on first call."""
        key = (config_hash(cfg, ("data",)), cfg.train.seed, limit)

        def load():
            if key not in self.sets:
                self.sets[key] = load_training_set(self.data_dir, cfg, limit=limit, progress=self.progress)
            return self.sets[key]

        return load
