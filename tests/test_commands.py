"""Tests for ifmatch.commands: the train and match subcommands are registered from here, and the loss figure
that the train command writes after a run (the method modules themselves draw nothing)."""

from __future__ import annotations

import shutil

from _fixtures import humans_dir, quick_cfg, quick_run, train_set  # noqa: F401
from ifmatch import commands
from ifmatch.cli import build_parser


def test_train_and_match_are_registered_here():
    sub = build_parser()._subparsers._group_actions[0].choices
    assert sub["train"].get_default("func") is commands._cli_train
    assert sub["match"].get_default("func") is commands._cli_match


def test_write_loss_figure(quick_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(quick_run["dir"], run)
    assert not (run / "loss_curves.png").exists()
    commands.write_loss_figure(run)
    png = (run / "loss_curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    (run / "log.jsonl").write_text("")
    (run / "loss_curves.png").unlink()
    commands.write_loss_figure(run)  # an empty log: no figure, no error
    commands.write_loss_figure(tmp_path / "nothing_here")
    assert not (run / "loss_curves.png").exists()
