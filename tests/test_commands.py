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


class _Stop(BaseException):
    """Raised by a spy once it has seen what it was called with."""


def test_fast_applies_its_settings_before_set(tmp_path, monkeypatch):
    import pytest

    from ifmatch.config import FAST_OVERRIDES, apply_overrides, get_preset
    from ifmatch.eval import benchmark

    seen = []

    def spy_matcher(checkpoint, overrides=()):
        seen.append(list(overrides))
        raise _Stop

    def spy_build(names, checkpoint, surface_only, overrides, cache_dir=None):
        seen.append(list(overrides))
        raise _Stop

    monkeypatch.setattr(commands, "Matcher", spy_matcher)
    monkeypatch.setattr(benchmark, "build_methods", spy_build)
    monkeypatch.setattr(benchmark, "_plan_from_args", lambda args: None)
    monkeypatch.setattr(benchmark, "check_out_dir", lambda out, plan: None)
    a, b = tmp_path / "a.xyz", tmp_path / "b.xyz"
    for f in (a, b):
        f.write_text("".join(f"{i % 7} {i % 5} {i % 3}\n" for i in range(40)))
    parser = build_parser()
    for argv in (["match", str(a), str(b), "--out", str(tmp_path / "m.txt"), "--fast", "--set", "infer.n_points=700"],
                 ["evaluate", "--benchmark", str(tmp_path), "--out", str(tmp_path / "r"), "--fast", "--set",
                  "infer.n_points=700"]):
        args = parser.parse_args(argv)
        with pytest.raises(_Stop):
            args.func(args)
        assert seen[-1][:len(FAST_OVERRIDES)] == list(FAST_OVERRIDES) and "infer.n_points=700" in seen[-1]
        cfg = apply_overrides(get_preset("cpu"), seen[-1])  # a later --set wins
        assert (cfg.infer.stage1_steps, cfg.infer.n_points, cfg.infer.stage2_target_points) == (40, 700, 2500)
    args = parser.parse_args(["match", str(a), str(b), "--out", str(tmp_path / "m.txt")])
    with pytest.raises(_Stop):
        args.func(args)
    assert not set(FAST_OVERRIDES) & set(seen[-1])  # without --fast: none of them
    # --refine: the field refinement's settings, after --fast's and before --set's
    from ifmatch.config import REFINE_OVERRIDES

    for cmd in (["match", str(a), str(b), "--out", str(tmp_path / "m.txt")],
                ["evaluate", "--benchmark", str(tmp_path), "--out", str(tmp_path / "r")]):
        args = parser.parse_args(cmd + ["--fast", "--refine", "--set", "infer.refine_steps=7"])
        with pytest.raises(_Stop):
            args.func(args)
        n = len(FAST_OVERRIDES)
        assert seen[-1][:n + len(REFINE_OVERRIDES)] == list(FAST_OVERRIDES) + list(REFINE_OVERRIDES)
        assert apply_overrides(get_preset("cpu"), seen[-1]).infer.refine_steps == 7
        args = parser.parse_args(cmd)
        with pytest.raises(_Stop):
            args.func(args)
        assert apply_overrides(get_preset("cpu"), seen[-1]).infer.refine_steps == 0
    assert apply_overrides(get_preset("cpu"), list(REFINE_OVERRIDES)).infer.refine_steps > 0
    # --zoomout: the map refinement's setting, after --refine's and before --set's
    from ifmatch.config import ZOOMOUT_OVERRIDES

    for cmd in (["match", str(a), str(b), "--out", str(tmp_path / "m.txt")],
                ["evaluate", "--benchmark", str(tmp_path), "--out", str(tmp_path / "r")]):
        args = parser.parse_args(cmd + ["--refine", "--zoomout", "--set", "infer.zoomout_k_init=30"])
        with pytest.raises(_Stop):
            args.func(args)
        assert seen[-1][:len(REFINE_OVERRIDES) + len(ZOOMOUT_OVERRIDES)] == \
            list(REFINE_OVERRIDES) + list(ZOOMOUT_OVERRIDES)
        cfg = apply_overrides(get_preset("cpu"), seen[-1])
        assert (cfg.infer.map_refine, cfg.infer.zoomout_k_init) == ("zoomout", 30)
        args = parser.parse_args(cmd)
        with pytest.raises(_Stop):
            args.func(args)
        assert apply_overrides(get_preset("cpu"), seen[-1]).infer.map_refine == "none"
