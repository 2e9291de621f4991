"""ifmatch.studies.runs: a config trained once per run folder (reused when finished, resumed when killed), and
the checks of a study's folders before its first training."""

import json

import pytest

from _fixtures import humans_dir  # noqa: F401  (session fixture: anny bodies)
from _studies import tiny_bench  # noqa: F401
from ifmatch.config import config_hash, get_preset
from ifmatch.errors import InputError
from ifmatch.studies import runs


def test_train_or_reuse_reuses_finished_runs_and_resumes_killed_ones(tmp_path, monkeypatch):
    calls = []

    def fake_train(cfg, data, run_dir, *, resume, progress, device):
        calls.append({"data": data, "resume": resume})
        (run_dir / "last.pt").parent.mkdir(parents=True, exist_ok=True)
        (run_dir / "last.pt").write_bytes(b"checkpoint")
        return {"steps": 3, "seconds": 1.5, "stopped": "max_steps", "last": {"loss": 1.0}, "other": "dropped"}

    monkeypatch.setattr(runs, "train", fake_train)
    cfg, run = get_preset("quick"), tmp_path / "run"
    loads = []
    r = runs.train_or_reuse(cfg, lambda: loads.append(1) or "data", run, progress=False)
    assert not r["reused"] and r["checkpoint"] == run / "last.pt" and calls == [{"data": "data", "resume": False}]
    assert r["summary"] == {"steps": 3, "seconds": 1.5, "stopped": "max_steps", "last": {"loss": 1.0}}
    assert json.loads((run / runs.DONE_FILE).read_text())["config_hash"] == config_hash(cfg)
    again = runs.train_or_reuse(cfg, lambda: pytest.fail("a finished run loads no data"), run, progress=False)
    assert again["reused"] and again["summary"] == r["summary"] and len(calls) == 1
    (run / runs.DONE_FILE).unlink()  # killed after its last checkpoint: resumed
    runs.train_or_reuse(cfg, lambda: "data", run, progress=False)
    assert calls[-1]["resume"] is True
    # an inference setting added or changed after the training does not make the run unfinished
    from dataclasses import replace
    later = replace(cfg, infer=replace(cfg.infer, stage2_steps=cfg.infer.stage2_steps + 1))
    assert runs.train_or_reuse(later, lambda: pytest.fail("reused"), run, progress=False)["reused"]
    done = json.loads((run / runs.DONE_FILE).read_text())
    assert done["training_hash"] == config_hash(cfg, runs.TRAINING_SECTIONS)
    # a done file from before the training hash: matched on the whole config, as it was written
    (run / runs.DONE_FILE).write_text(json.dumps({"config_hash": config_hash(cfg), "summary": {}}))
    assert runs.train_or_reuse(cfg, lambda: pytest.fail("reused"), run, progress=False)["reused"]
    other = get_preset("cpu")  # another config in the same folder is not "finished"
    runs.train_or_reuse(other, lambda: "data", run, progress=False)
    assert len(calls) == 3 and loads == [1]


def test_folders_are_checked(humans_dir, tiny_bench, tmp_path):  # noqa: F811
    assert runs.read_split(humans_dir)["train"]
    with pytest.raises(InputError, match="no split.json"):
        runs.read_split(tmp_path)
    (tmp_path / "split.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        runs.read_split(tmp_path)
    runs.check_benchmark(tiny_bench, ["noisy_cloud"])
    with pytest.raises(InputError, match=r"\['remeshed'\] not in"):
        runs.check_benchmark(tiny_bench, ["noisy_cloud", "remeshed"])
    with pytest.raises(InputError, match="variants.json"):
        runs.check_benchmark(tmp_path, ["noisy_cloud"])
