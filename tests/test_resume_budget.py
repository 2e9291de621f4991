"""A run that stopped at its budget can be resumed with a larger budget, but not with other settings."""

import pytest
from _fixtures import humans_dir, quick_cfg, train_set  # noqa: F401

from ifmatch import checkpoint as C
from ifmatch import train as T
from ifmatch.errors import CheckpointError


def test_budget_fields_may_change_on_resume(train_set, tmp_path):  # noqa: F811
    run = tmp_path / "run"
    T.train(quick_cfg("train.max_steps=4", "train.max_minutes=0.5"), train_set, run, progress=False)
    more = quick_cfg("train.max_steps=8", "train.max_minutes=5", "train.checkpoint_every=3", "infer.stage2_steps=7")
    assert T.resume_key(more) == T.resume_key(quick_cfg("train.max_steps=4", "train.max_minutes=0.5"))
    summary = T.train(more, train_set, run, resume=True, progress=False)
    assert summary["steps"] == 8


@pytest.mark.parametrize("override", ["train.lr=0.01", "loss.sdr=0", "model.latent_dim=8", "train.seed=3"])
def test_other_changes_refuse_to_resume(train_set, tmp_path, override):  # noqa: F811
    run = tmp_path / "run"
    T.train(quick_cfg("train.max_steps=2"), train_set, run, progress=False)
    with pytest.raises(CheckpointError, match="another config"):
        T.train(quick_cfg("train.max_steps=4", override), train_set, run, resume=True, progress=False)


def test_export_drops_the_optimizer_and_loads(train_set, tmp_path):  # noqa: F811
    import torch

    run = tmp_path / "run"
    T.train(quick_cfg("train.max_steps=3"), train_set, run, progress=False)
    dst = C.export_checkpoint(run / "last.pt", tmp_path / "ship.pt", provenance={"command": "x", "seed": 0})
    assert dst.stat().st_size < (run / "last.pt").stat().st_size
    info = C.describe_checkpoint(dst)
    assert info["step"] == 3 and info["provenance"]["seed"] == 0 and info["provenance"]["exported_from_step"] == 3
    m1, _, _ = C.load_model(run / "last.pt")
    m2, _, _ = C.load_model(dst)
    x = torch.rand(1, 5, 3)
    z = m1.latents.weight[:1]
    assert torch.equal(m1.deform(z, x), m2.deform(z, x))
