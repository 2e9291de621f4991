"""Shared session fixtures for the train / infer / match tests: a tiny anny data set and a quick model.

Import the fixtures into a test module with ``from _fixtures import humans_dir, quick_run`` (pytest puts
``tests/`` on ``sys.path``). pytest makes one fixture definition per importing module, so the expensive
builds are memoised here in a module-level dict: the data set is generated once and the model trained once
per session, whichever test file asks first.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

N_TRAIN, N_TEST = 6, 2
TOPOLOGY = "notoes_collapse10pc"
QUICK_STEPS = 60
_BUILT: dict[str, object] = {}


def _once(key: str, build):
    if key not in _BUILT:
        _BUILT[key] = build()
    return _BUILT[key]


@pytest.fixture(scope="session")
def humans_dir(tmp_path_factory) -> Path:
    """6 training + 2 test anny bodies of the coarse topology (one shared folder for the session)."""

    def build():
        from ifmatch.data.humans import make_humans

        d = tmp_path_factory.mktemp("humans") / "data"
        make_humans(d, n_train=N_TRAIN, n_test=N_TEST, seed=0, topology=TOPOLOGY, progress=False)
        return d

    return _once("humans", build)


def quick_cfg(*overrides: str):
    """The quick preset with a test-sized budget (no wall-time cap on training nor on the fits, so a slow shared
    machine changes nothing: the quick preset's 30 s per fit would cut fits short under load)."""
    from ifmatch.config import apply_overrides, get_preset

    # canonical test bodies: no orientation search (ifmatch.orient; tests/test_orient.py runs it)
    return apply_overrides(get_preset("quick"), ["train.max_minutes=none", "infer.time_budget_s=none",
                                                 "infer.orient=canonical", *overrides])


@pytest.fixture(scope="session")
def train_set(humans_dir):
    """The preprocessed training set of :func:`humans_dir` under the quick preset."""
    from ifmatch.train import load_training_set

    return _once("train_set", lambda: load_training_set(humans_dir, quick_cfg(), workers=1, progress=False))


@pytest.fixture(scope="session")
def quick_run(humans_dir, train_set, tmp_path_factory) -> dict:
    """A quick model trained once for QUICK_STEPS steps, logging every step.

    Returns dict(dir=run folder, ckpt=last.pt, cfg=Config, rows=log rows, summary=train()'s summary).
    """

    def build():
        from ifmatch.train import read_log, train

        cfg = quick_cfg(f"train.max_steps={QUICK_STEPS}", "train.log_every=1")
        out = tmp_path_factory.mktemp("quick_run")
        summary = train(cfg, train_set, out, progress=False)
        return {"dir": out, "ckpt": out / "last.pt", "cfg": cfg, "rows": read_log(out / "log.jsonl"),
                "summary": summary}

    return _once("quick_run", build)


def subprocess_env() -> dict:
    env = dict(os.environ)
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", IFMATCH_MODE="quick", PYTHONUNBUFFERED="1")
    env.pop("IFMATCH_DEBUG", None)
    return env


def run_ifmatch(*args: str, timeout: float = 1800) -> subprocess.CompletedProcess:  # a hang guard, not a timing
    """``python -m ifmatch ARGS`` in a fresh interpreter (for exit codes and what reaches the terminal)."""
    return subprocess.run([sys.executable, "-m", "ifmatch", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=subprocess_env())
