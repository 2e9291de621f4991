"""Tests for ifmatch.checkpoint: the safe format (weights_only, no code runs), checksums, the stored template,
format numbers instead of package versions, conversion of old files, resume state, inference-only overrides,
devices, divergence, the shipped model (it loads and fits a 200-point cloud) and crafted broken checkpoints."""

from __future__ import annotations

import io
import json
import pickle
import shutil
import struct
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from _fixtures import humans_dir, quick_cfg, quick_run, train_set  # noqa: F401
from ifmatch import cli
from ifmatch import checkpoint as C
from ifmatch import train as T
from ifmatch.config import get_preset, to_dict
from ifmatch.data.io import Shape, load_mesh, save_cloud
from ifmatch.errors import CheckpointError, DivergenceError, IfmatchError, InputError
from ifmatch.match import Matcher
from ifmatch.model import IFMatchModel


# ----------------------------------------------------------------------------------------------------------
# a small synthetic checkpoint (no anny, no training): quick-preset model + an icosphere template
# ----------------------------------------------------------------------------------------------------------
def _sphere_template(subdiv: int = 2, seed: int = 0) -> dict:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdiv, radius=0.8)
    v, f = m.vertices.astype(np.float32), m.faces.astype(np.int64)
    rng = np.random.default_rng(seed)
    fid = rng.integers(0, len(f), 400)
    bary = rng.dirichlet(np.ones(3), 400).astype(np.float32)
    pts = np.einsum("nk,nkd->nd", bary.astype(np.float64), v.astype(np.float64)[f[fid]]).astype(np.float32)
    normals = m.face_normals[fid].astype(np.float32)
    vol = rng.uniform(-1, 1, (600, 3)).astype(np.float32)
    sdf = (np.linalg.norm(vol, axis=1) - 0.8).astype(np.float32)
    return dict(vertices=v, faces=f, surface_points=pts, surface_normals=normals, surface_face_ids=fid,
                surface_barycentric=bary, volume_points=vol, volume_sdf=sdf, sdf_method="exact")


class _Data:
    """What save_checkpoint reads from a TrainingSet."""

    def __init__(self, template: dict, n: int):
        self.template = template
        self.names = [f"s{i}" for i in range(n)]

    def fingerprint(self) -> str:
        return "f" * 16


N_SHAPES = 3


def _model(seed: int = 3) -> IFMatchModel:
    torch.manual_seed(seed)
    return IFMatchModel(get_preset("quick").model, N_SHAPES).eval()


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> dict:
    """A format-2 checkpoint of an untrained quick model with a sphere template, and its pieces."""
    d = tmp_path_factory.mktemp("small")
    model, cfg, data = _model(), get_preset("quick"), _Data(_sphere_template(), N_SHAPES)
    C.save_checkpoint(d / "m.pt", model, None, cfg, 7, data)
    return {"path": d / "m.pt", "model": model, "cfg": cfg, "data": data, "bytes": (d / "m.pt").read_bytes()}


def _raw(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def _write(state: dict, path: Path, *, fix_digest: bool = True) -> Path:
    """Write a (tampered) state; with ``fix_digest`` its checksum is recomputed, so only the check under test
    can refuse it."""
    state = dict(state)
    if fix_digest:
        state["sha256"] = C.state_digest(state)
    torch.save(state, path)
    return path


def _one_line(exc: BaseException) -> str:
    msg = str(exc)
    assert "\n" not in msg and 0 < len(msg) < 600, msg
    return msg


# ----------------------------------------------------------------------------------------------------------
# the Template
# ----------------------------------------------------------------------------------------------------------
def test_template_accepts_a_preprocessed_template_and_reads_like_a_dict():
    arrays = _sphere_template()
    t = C.Template.from_arrays(arrays)
    assert t.keys() == list(C.Template.__dataclass_fields__)
    assert t["vertices"] is t.vertices and "faces" in t and "sdf_method" not in t
    for k, a in t.arrays().items():
        np.testing.assert_array_equal(a, arrays[k])
    assert {k: v.dtype for k, v in t.tensors().items()}["vertices"] == torch.float32


def _broken(**change):
    a = _sphere_template()
    a.update({k: (v(a) if callable(v) else v) for k, v in change.items()})
    return a


@pytest.mark.parametrize("change, message", [
    (dict(vertices=lambda a: a["vertices"][:10], faces=lambda a: a["faces"][:1] % 10), "10 vertices"),
    (dict(vertices=lambda a: a["vertices"].astype(np.float16)), "vertices must be float32 or float64"),
    (dict(faces=lambda a: a["faces"].astype(np.float32)), "faces must be int32 or int64"),
    (dict(vertices=lambda a: np.where(np.arange(len(a["vertices"]))[:, None] == 5, np.nan, a["vertices"])
          .astype(np.float32)), "vertices holds NaN"),
    (dict(volume_sdf=lambda a: np.full_like(a["volume_sdf"], np.inf)), "volume_sdf holds NaN or inf"),
    (dict(faces=lambda a: a["faces"] + 1), "faces index vertices"),
    (dict(surface_face_ids=lambda a: a["surface_face_ids"] + 10_000), "surface_face_ids run"),
    (dict(vertices=lambda a: a["vertices"][:, :2]), "vertices must have shape"),
    (dict(surface_normals=lambda a: a["surface_normals"][:5]), "surface_normals must have shape"),
    (dict(volume_sdf=lambda a: a["volume_sdf"][:, None]), "volume_sdf must have shape"),
    (dict(surface_barycentric=lambda a: a["surface_barycentric"] * 2), "barycentric"),
    (dict(surface_normals=lambda a: a["surface_normals"] * 3), "not unit"),
    (dict(volume_points=lambda a: a["volume_points"][:0], volume_sdf=lambda a: a["volume_sdf"][:0]), "volume samples"),
])
def test_template_validation(change, message):
    with pytest.raises(InputError) as e:
        C.Template.from_arrays(_broken(**change))
    assert message in _one_line(e.value)


def test_template_missing_array():
    a = _sphere_template()
    del a["volume_sdf"]
    with pytest.raises(InputError, match="missing.*volume_sdf"):
        C.Template.from_arrays(a)


# ----------------------------------------------------------------------------------------------------------
# the format: plain values and tensors only, round trip, checksum
# ----------------------------------------------------------------------------------------------------------
def test_round_trip_with_a_weights_only_load(small):
    raw = _raw(small["path"])  # the whole file is tensors and plain values
    assert raw["format"] == C.CHECKPOINT_FORMAT == 2 and raw["resume"] is None
    model, cfg, state = C.load_model(small["path"])
    assert cfg == small["cfg"] and state["step"] == 7 and state["train_names"] == small["data"].names
    assert not model.training and isinstance(state["template"], C.Template)
    for k, a in C.template_of(state).arrays().items():
        assert a.dtype == small["data"].template[k].dtype
        np.testing.assert_array_equal(a, small["data"].template[k])
    x = torch.rand(2, 50, 3, generator=torch.Generator().manual_seed(0)) * 2 - 1
    z = small["model"].latents.weight[:2].detach()
    with torch.no_grad():
        assert torch.equal(model.sdf(z, x), small["model"].sdf(z, x))
        assert torch.equal(model.deform(z, x), small["model"].deform(z, x))


def test_digest_covers_every_tensor_and_value(small):
    raw = _raw(small["path"])
    d = C.state_digest(raw)
    assert d == raw["sha256"] and len(d) == 64
    w = dict(raw["model"]); k = next(iter(w)); w[k] = w[k].clone(); w[k].view(-1)[0] += 1e-6
    assert C.state_digest({**raw, "model": w}) != d
    assert C.state_digest({**raw, "step": 8}) != d
    assert C.state_digest({**raw, "config": {**raw["config"], "name": "x"}}) != d
    assert C.state_digest(dict(reversed(list(raw.items())))) == d  # key order does not matter


def _offset_of(blob: bytes, t: torch.Tensor) -> int:
    """Where a tensor's bytes sit in a checkpoint file (stored uncompressed)."""
    pos = blob.find(t.contiguous().numpy().tobytes())
    assert pos > 0
    return pos


def test_flipped_weight_bytes_are_refused(small, tmp_path):
    raw = _raw(small["path"])
    w = raw["model"]["latents.weight"]
    blob = bytearray(small["bytes"])
    blob[_offset_of(small["bytes"], w) + 5] ^= 0x10
    bad = tmp_path / "flip.pt"
    bad.write_bytes(bytes(blob))
    # torch itself reads the damaged file without a word and the weights differ: only the checksum notices
    assert not torch.equal(_raw(bad)["model"]["latents.weight"], w)
    with pytest.raises(CheckpointError) as e:
        C.load_model(bad)
    assert "checksum" in _one_line(e.value)


def test_nan_weights_are_refused_on_load_and_never_written(small, tmp_path):
    raw = _raw(small["path"])
    w = dict(raw["model"]); k = next(iter(w)); w[k] = w[k].clone(); w[k].view(-1)[3] = float("nan")
    with pytest.raises(CheckpointError) as e:
        C.load_model(_write({**raw, "model": w}, tmp_path / "nan.pt"))
    assert "NaN or inf" in _one_line(e.value)
    good = tmp_path / "last.pt"
    shutil.copy(small["path"], good)
    model = _model()
    with torch.no_grad():
        next(model.parameters()).view(-1)[0] = float("inf")
    with pytest.raises(DivergenceError) as e:
        C.save_checkpoint(good, model, None, small["cfg"], 8, small["data"])
    assert "NaN or inf" in _one_line(e.value)
    assert good.read_bytes() == small["bytes"]


def test_checkpoint_atomic_when_save_crashes(small, tmp_path, monkeypatch):
    ckpt = tmp_path / "last.pt"
    shutil.copy(small["path"], ckpt)

    def crashing_save(obj, fh, *a, **k):
        fh.write(b"half a checkpoint")
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(torch, "save", crashing_save)
    with pytest.raises(OSError, match="simulated"):
        C.save_checkpoint(ckpt, _model(), None, small["cfg"], 1, small["data"])
    assert ckpt.read_bytes() == small["bytes"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.pt"]


def test_the_package_version_does_not_matter_but_the_format_does(small, tmp_path):
    raw = _raw(small["path"])
    _, _, state = C.load_model(_write({**raw, "ifmatch_version": "9.9.9"}, tmp_path / "v.pt"))
    assert state["ifmatch_version"] == "9.9.9"
    with pytest.raises(CheckpointError) as e:
        C.load_model(_write({**raw, "format": 3}, tmp_path / "f3.pt"))
    assert "format 3" in _one_line(e.value) and "upgrade" in str(e.value)
    with pytest.raises(CheckpointError) as e:
        C.load_model(_write({**raw, "format": 1}, tmp_path / "f1.pt"))
    assert C.CONVERT_HINT in _one_line(e.value)


def test_config_fields_missing_from_an_old_checkpoint_take_defaults(small, tmp_path):
    raw = _raw(small["path"])
    cfg = json.loads(json.dumps(raw["config"]))
    del cfg["infer"]["chamfer_trim"], cfg["model"]["test_time_dropout"]
    _, loaded, _ = C.load_model(_write({**raw, "config": cfg}, tmp_path / "old.pt"))
    assert loaded.infer.chamfer_trim == 0.0 and loaded.model.test_time_dropout is False
    assert loaded.model == small["cfg"].model
    cfg["infer"]["no_such_field"] = 1
    with pytest.raises(CheckpointError) as e:
        C.load_model(_write({**raw, "config": cfg}, tmp_path / "unknown.pt"))
    assert "infer.no_such_field" in _one_line(e.value)


def test_weights_that_do_not_fit_the_config_are_refused_before_allocating(small, tmp_path):
    raw = _raw(small["path"])
    for latent_dim in (8, 10**9):  # the second would need ~100 TB if the model were built for real
        cfg = json.loads(json.dumps(raw["config"]))
        cfg["model"]["latent_dim"] = latent_dim
        with pytest.raises(CheckpointError) as e:
            C.load_model(_write({**raw, "config": cfg}, tmp_path / f"l{latent_dim}.pt"))
        assert "do not fit the config" in _one_line(e.value)


def test_a_stored_template_of_ten_vertices_is_refused(small, tmp_path):
    raw = _raw(small["path"])
    tpl = dict(raw["template"])
    tpl["vertices"] = tpl["vertices"][:10]
    tpl["faces"] = tpl["faces"][:1] % 10
    with pytest.raises(CheckpointError) as e:
        C.load_model(_write({**raw, "template": tpl}, tmp_path / "t10.pt"))
    assert "template" in _one_line(e.value) and "10 vertices" in str(e.value)
    with pytest.raises(CheckpointError, match="no template"):
        C.template_of({**raw, "template": None})


def test_missing_and_foreign_files(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        C.read_checkpoint(tmp_path / "missing.pt")
    torch.save({"model": {}}, tmp_path / "x.pt")
    with pytest.raises(CheckpointError, match="not an ifmatch checkpoint"):
        C.read_checkpoint(tmp_path / "x.pt")


@pytest.mark.parametrize("keep", [0.5, 0.02, 0.0])
def test_truncated_checkpoint_is_a_checkpoint_error(small, tmp_path, keep):
    bad = tmp_path / "cut.pt"
    bad.write_bytes(small["bytes"][: int(len(small["bytes"]) * keep)])
    with pytest.raises(CheckpointError) as e:
        C.read_checkpoint(bad)
    assert "unreadable or corrupt" in _one_line(e.value)


# ----------------------------------------------------------------------------------------------------------
# pickles that run code are never loaded
# ----------------------------------------------------------------------------------------------------------
class _Payload:
    """Unpickling this creates ``marker`` (what an attacker's code would do first)."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _evil_files(d: Path, small) -> tuple[Path, list[Path]]:
    marker = d / "PWNED"
    raw = _raw(small["path"])
    files = [d / "evil_plain.pt", d / "evil_inside.pt", d / "evil_legacy.pt"]
    torch.save(_Payload(marker), files[0])
    torch.save({**raw, "provenance": {"x": _Payload(marker)}}, files[1])  # looks like a format-2 checkpoint
    with open(files[2], "wb") as fh:  # not a torch zip at all: a bare pickle
        pickle.dump({"format": 2, "evil": _Payload(marker)}, fh, protocol=2)
    return marker, files


def test_malicious_pickle_runs_nothing(small, tmp_path, train_set):  # noqa: F811
    from ifmatch.eval.benchmark import build_methods

    marker, files = _evil_files(tmp_path, small)
    for f in files:
        for load in (C.read_checkpoint, C.load_model, C.describe_checkpoint, Matcher,
                     lambda p: build_methods(["euclidean", "surface_only"], surface_only_checkpoint=p),
                     lambda p: build_methods(["ifmatch"], checkpoint=p),
                     lambda p: C.export_checkpoint(p, tmp_path / "exp.pt")):
            with pytest.raises(CheckpointError) as e:
                load(f)
            # named as what it is, and no advice to unpickle it
            assert "Python objects" in _one_line(e.value) and "open" in str(e.value), str(e.value)
            assert "--trust-pickle" not in str(e.value) and not marker.exists()
        with pytest.raises(InputError, match="--trust-pickle"):
            C.convert_checkpoint(f, tmp_path / "conv.pt")  # without the flag nothing is unpickled
        assert not marker.exists()
        run = tmp_path / f"run_{f.stem}"
        run.mkdir()
        shutil.copy(f, run / "last.pt")
        with pytest.raises(CheckpointError, match="Python objects"):
            T.train(quick_cfg("train.max_steps=1"), train_set, run, resume=True, progress=False)
        assert not marker.exists()
    # the payloads are real: an unsafe load of each one does create the marker
    for f in files:
        with open(f, "rb") as fh:
            torch.load(f, weights_only=False) if zipfile.is_zipfile(f) else pickle.load(fh)
        assert marker.exists()
        marker.unlink()


def test_malicious_checkpoint_on_the_command_line(small, tmp_path, humans_dir, capsys):  # noqa: F811
    marker, files = _evil_files(tmp_path, small)
    a, b = humans_dir / "meshes" / "tr_reg_006.ply", humans_dir / "meshes" / "tr_reg_007.ply"
    for f in files:
        rc = cli.main(["match", str(a), str(b), "--out", str(tmp_path / "map.txt"), "--checkpoint", str(f)])
        err = capsys.readouterr().err
        assert rc == 2 and "Python objects" in err and len(err.strip().splitlines()) == 1
        assert not marker.exists() and not (tmp_path / "map.txt").exists()


# ----------------------------------------------------------------------------------------------------------
# converting an old (format-1) checkpoint
# ----------------------------------------------------------------------------------------------------------
def _format1(small, path: Path, optimizer=None) -> Path:
    """A checkpoint as ifmatch 0.1.0 wrote it: numpy template arrays inside a pickle, a version check."""
    tpl = {k: np.asarray(small["data"].template[k]) for k in C.Template.__dataclass_fields__}
    torch.save({"format": 1, "ifmatch_version": "0.1.0", "config": to_dict(small["cfg"]), "config_hash": "x",
                "n_shapes": N_SHAPES, "model": small["model"].state_dict(), "optimizer": optimizer, "step": 7,
                "train_names": small["data"].names, "data_fingerprint": "f" * 16,
                "extra": {"template": tpl, "provenance": {"command": "ifmatch train", "seed": np.int64(0)}}}, path)
    return path


def test_convert_an_old_checkpoint(small, tmp_path):
    old = _format1(small, tmp_path / "old.pt")
    with pytest.raises(CheckpointError) as e:
        C.load_model(old)
    assert C.CONVERT_HINT in _one_line(e.value)
    with pytest.raises(InputError, match="--trust-pickle"):
        C.convert_checkpoint(old, tmp_path / "new.pt")
    assert not (tmp_path / "new.pt").exists()
    C.convert_checkpoint(old, tmp_path / "new.pt", trust_pickle=True)
    model, cfg, state = C.load_model(tmp_path / "new.pt")
    assert cfg == small["cfg"] and state["step"] == 7 and state["resume"] is None
    assert all(torch.equal(v, small["model"].state_dict()[k]) for k, v in model.state_dict().items())
    prov = state["provenance"]
    assert prov["command"] == "ifmatch train" and prov["seed"] == 0 and prov["converted_from"]["format"] == 1
    for k, a in state["template"].arrays().items():
        np.testing.assert_array_equal(a, small["data"].template[k])
    with pytest.raises(InputError, match="already in checkpoint format 2"):
        C.convert_checkpoint(tmp_path / "new.pt", tmp_path / "again.pt", trust_pickle=True)


def test_export_model_script_converts(small, tmp_path, capsys):
    import importlib.util

    script = Path(__file__).parents[1] / "data_scripts" / "export_model.py"
    spec = importlib.util.spec_from_file_location("export_model", script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    old = _format1(small, tmp_path / "old.pt")
    assert mod.main(["--convert", str(old), str(tmp_path / "new.pt")]) == 2
    assert "--trust-pickle" in capsys.readouterr().err
    assert mod.main(["--convert", str(old), str(tmp_path / "new.pt"), "--trust-pickle"]) == 0
    assert json.loads(capsys.readouterr().out.rsplit("}", 1)[0] + "}")["format"] == 2


def test_train_resume_over_a_format1_checkpoint_is_one_line_before_preprocessing(small, tmp_path, monkeypatch,
                                                                                  capsys):
    run = tmp_path / "run"
    run.mkdir()
    before = _format1(small, run / "last.pt").read_bytes()
    monkeypatch.setattr(T, "load_training_set", lambda *a, **k: pytest.fail("preprocessed before the check"))
    rc = cli.main(["train", "--preset", "quick", "--data", str(tmp_path), "--out", str(run), "--resume"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "format-1" in err[0] and "--convert" in err[0] and "--trust-pickle" in err[0]
    assert (run / "last.pt").read_bytes() == before


# ----------------------------------------------------------------------------------------------------------
# resume state, export
# ----------------------------------------------------------------------------------------------------------
class _Killed(Exception):
    pass


def test_resume_state_is_safe_and_continues_bit_for_bit_with_dropout(train_set, tmp_path, monkeypatch):  # noqa: F811
    """Dropout draws from torch's global RNG: the checkpoint stores its state, so a run killed after its
    step-6 checkpoint and resumed gives the losses of the unbroken run exactly."""
    cfg = quick_cfg("train.max_steps=12", "train.log_every=1", "train.checkpoint_every=6", "model.dropout=0.3")
    T.train(cfg, train_set, tmp_path / "ref", progress=False)
    ref = [{k: v for k, v in r.items() if k != "seconds"} for r in T.read_log(tmp_path / "ref" / "log.jsonl")]
    real, calls = T.make_batch, {"n": 0}

    def dying(*a, **k):
        calls["n"] += 1
        if calls["n"] == 9:
            raise _Killed
        return real(*a, **k)

    monkeypatch.setattr(T, "make_batch", dying)
    with pytest.raises(_Killed):
        T.train(cfg, train_set, tmp_path / "run", progress=False)
    monkeypatch.setattr(T, "make_batch", real)
    raw = _raw(tmp_path / "run" / "last.pt")  # optimizer and RNG state load with weights_only=True
    assert raw["step"] == 6 and raw["resume"]["torch_rng"].dtype == torch.uint8 and raw["resume"]["optimizer"]["state"]
    T.train(cfg, train_set, tmp_path / "run", resume=True, progress=False)
    got = [{k: v for k, v in r.items() if k != "seconds"} for r in T.read_log(tmp_path / "run" / "log.jsonl")]
    assert got == ref


def test_an_exported_model_cannot_be_resumed(quick_run, train_set, tmp_path):  # noqa: F811
    run = tmp_path / "run"
    run.mkdir()
    C.export_checkpoint(quick_run["ckpt"], run / "last.pt", provenance={"command": "x"})
    assert _raw(run / "last.pt")["resume"] is None
    with pytest.raises(CheckpointError, match="no optimiser state"):
        T.train(quick_run["cfg"], train_set, run, resume=True, progress=False)
    raw = _raw(quick_run["ckpt"])
    for resume in ({**raw["resume"], "torch_rng": torch.zeros(7, dtype=torch.uint8)},
                   {**raw["resume"], "optimizer": {"state": {}, "param_groups": []}}):
        _write({**raw, "resume": resume}, run / "last.pt")
        with pytest.raises(CheckpointError) as e:
            T.train(quick_run["cfg"], train_set, run, resume=True, progress=False)
        assert "does not fit this run" in _one_line(e.value)


# ----------------------------------------------------------------------------------------------------------
# devices, divergence
# ----------------------------------------------------------------------------------------------------------
def test_parse_device():
    assert C.parse_device("cpu") == torch.device("cpu")
    for bad in ("foo", "", "cuda:x", "mps:0" if not torch.backends.mps.is_available() else "foo"):
        with pytest.raises(InputError) as e:
            C.parse_device(bad)
        _one_line(e.value)
    if not torch.cuda.is_available():
        with pytest.raises(InputError, match="CUDA is not available"):
            C.parse_device("cuda")


def test_bad_device_in_load_model_and_train_cli(small, tmp_path, monkeypatch, capsys):
    with pytest.raises(InputError, match="unknown device"):
        C.load_model(small["path"], device="foo")
    monkeypatch.setattr(T, "load_training_set", lambda *a, **k: pytest.fail("preprocessed before the check"))
    for dev in ("foo",) + (() if torch.cuda.is_available() else ("cuda",)):
        rc = cli.main(["train", "--preset", "quick", "--data", str(tmp_path), "--out", str(tmp_path / "r"),
                       "--device", dev])
        err = capsys.readouterr().err
        assert rc == 2 and len(err.strip().splitlines()) == 1 and dev in err


def test_diverging_training_stops_with_one_line(train_set, tmp_path):  # noqa: F811
    cfg = quick_cfg("train.lr=1e4", "train.lr_latent=1e4", "train.max_steps=5", "train.log_every=1")
    with pytest.raises(DivergenceError) as e:
        T.train(cfg, train_set, tmp_path, progress=False)
    assert "diverged at step 2" in _one_line(e.value) and "no checkpoint" in str(e.value)
    assert not (tmp_path / "last.pt").exists()


def test_divergence_keeps_the_last_good_checkpoint(train_set, tmp_path, monkeypatch):  # noqa: F811
    real, calls = T.make_batch, {"n": 0}

    def poisoned(*a, **k):
        calls["n"] += 1
        batch = real(*a, **k)
        if calls["n"] == 8:
            batch["t_surface_gt"] = batch["t_surface_gt"] * float("nan")
        return batch

    monkeypatch.setattr(T, "make_batch", poisoned)
    with pytest.raises(DivergenceError) as e:
        T.train(quick_cfg("train.max_steps=10", "train.checkpoint_every=5"), train_set, tmp_path, progress=False)
    assert "step 8" in _one_line(e.value) and "(step 5) is kept" in str(e.value) and "surf" in str(e.value)
    model, _, state = C.load_model(tmp_path / "last.pt")
    assert state["step"] == 5 and all(torch.isfinite(p).all() for p in model.parameters())


# ----------------------------------------------------------------------------------------------------------
# overrides of a loaded model
# ----------------------------------------------------------------------------------------------------------
def test_only_inference_overrides_are_accepted(small):
    for key in ("model.latent_dim=999", "loss.surf=0", "train.lr=1", "data.n_sdr=5", "name=x"):
        with pytest.raises(InputError) as e:
            Matcher(small["path"], overrides=[key])
        assert repr(key.split("=")[0]) in _one_line(e.value)
    m = Matcher(small["path"], overrides=["infer.stage2_steps=3", "model.test_time_dropout=true"])
    assert m.cfg.infer.stage2_steps == 3 and m.cfg.model.test_time_dropout
    with pytest.raises(InputError, match="infer.stage2_steps must be an int"):
        Matcher(small["path"], overrides=["infer.stage2_steps=abc"])


# ----------------------------------------------------------------------------------------------------------
# the shipped model
# ----------------------------------------------------------------------------------------------------------
def test_shipped_model_is_format_2_with_its_provenance():
    path = C.default_checkpoint()
    assert path.stat().st_size <= 25 * 2**20
    assert _raw(path)["format"] == 2  # loads with weights_only=True
    info = C.describe_checkpoint(path)
    assert info["step"] == 3780 and info["n_training_shapes"] == 500 and info["config"] == "cpu"
    prov = info["provenance"]
    assert prov["command"].startswith("ifmatch train --preset cpu") and "--loss-weights upstream" in prov["command"]
    assert prov["converted_from"]["format"] == 1 and prov["exported_from_step"] == 3780


def test_wide_model_is_format_2_and_shares_the_shipped_template():
    """ifmatch/assets/model_wide.pt: the 2,000-body wide-family model (chosen on the open-world validation
    bodies); same topology and template arrays as the default model, so maps of the two are comparable."""
    path = C.default_checkpoint().parent / "model_wide.pt"
    assert path.stat().st_size <= 25 * 2**20 and _raw(path)["format"] == 2
    info = C.describe_checkpoint(path)
    assert info["step"] == 15000 and info["n_training_shapes"] == 2000 and info["config"] == "cpu"
    assert "--family wide" in info["provenance"]["command"]
    a = C.template_of(C.read_checkpoint(path))
    b = C.template_of(C.read_checkpoint(C.default_checkpoint()))
    assert np.array_equal(np.asarray(a["faces"]), np.asarray(b["faces"]))
    assert np.allclose(np.asarray(a["vertices"]), np.asarray(b["vertices"]))


# small budgets: ~1/5 of the cpu preset's steps, one start, the template's own vertices
SMALL_FIT = ["infer.time_budget_s=none", "infer.n_restarts=1", "infer.stage1_steps=20", "infer.stage2_steps=40",
             "infer.n_points=400", "infer.retrieval_points=128", "infer.dense_template_subdiv=0"]


def _cloud_pair(humans_dir):  # noqa: F811
    """200 points of one held-out body (a cloud, no faces) and another held-out body's mesh; source point i is
    vertex ``idx[i]`` of the topology, so the true match is target vertex ``idx[i]``."""
    split = json.loads((humans_dir / "split.json").read_text())["test"]
    a, b = (load_mesh(humans_dir / "meshes" / f"{n}.ply") for n in split[:2])
    idx = np.random.default_rng(0).choice(len(a.vertices), 200, replace=False)
    return Shape(vertices=a.vertices[idx], faces=None), b, idx


def test_shipped_model_fits_a_200_point_cloud(humans_dir):  # noqa: F811
    """The shipped model through Matcher (what `ifmatch match` and `make demo` run). Measured on the 2-core
    machine: mean error 0.082 m for this pair at these budgets (0.050 m with the cpu preset's full budget),
    Euclidean nearest neighbour 0.239 m, a random map 0.75 m. Asserted: below 0.6x nearest neighbour and below
    0.15 m (a map through a reversed template index gives 0.98 m: red)."""
    src, tgt, idx = _cloud_pair(humans_dir)
    matcher = Matcher(overrides=SMALL_FIT)
    res, _ = matcher.match(src, tgt)
    p2p = res.p2p_src_to_tgt
    assert p2p.shape == (200,) and p2p.dtype == np.int64 and p2p.min() >= 0 and p2p.max() < len(tgt.vertices)
    assert len(np.unique(p2p)) > 100  # not a collapse onto a few points
    err = np.linalg.norm(tgt.vertices[p2p] - tgt.vertices[idx], axis=1).mean()
    nn = np.linalg.norm(tgt.vertices[cKDTree(tgt.vertices).query(src.vertices)[1]] - tgt.vertices[idx], axis=1).mean()
    assert err < 0.6 * nn and err < 0.15, (err, nn)


def test_shipped_model_on_the_command_line(humans_dir, tmp_path, capsys):  # noqa: F811
    """`ifmatch match` with the default model end to end (tiny budgets: the plumbing, not the accuracy)."""
    src, tgt, _ = _cloud_pair(humans_dir)
    save_cloud(tmp_path / "src.ply", src.vertices)
    split = json.loads((humans_dir / "split.json").read_text())["test"]
    tiny = [*SMALL_FIT, "infer.stage1_steps=2", "infer.stage2_steps=2", "infer.retrieval_points=32"]
    args = ["match", str(tmp_path / "src.ply"), str(humans_dir / "meshes" / f"{split[1]}.ply"), "--out",
            str(tmp_path / "map.txt")]
    assert cli.main([*args, *[x for s in tiny for x in ("--set", s)]]) == 0
    m = np.loadtxt(tmp_path / "map.txt", dtype=np.int64)
    assert m.shape == (200,) and m.min() >= 0 and m.max() < len(tgt.vertices)
    assert "wrote" in capsys.readouterr().out
    assert cli.main([*args, "--set", "loss.surf=0"]) == 2
    err = capsys.readouterr().err
    assert "'loss.surf'" in err and len(err.strip().splitlines()) == 1


# ----------------------------------------------------------------------------------------------------------
# fuzz: broken files end in one line or a valid model
# ----------------------------------------------------------------------------------------------------------
def _zip_entries(blob: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(blob)) as z:
        return {i.filename: z.read(i.filename) for i in z.infolist()}


def _rezip(entries: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
        for name, data in entries.items():
            z.writestr(name, data)
    return buf.getvalue()


def _fuzz_cases(small) -> list[tuple[str, bytes | dict]]:
    """Checkpoint-specific broken files: (name, file bytes) or (name, state dict to write). The generic
    variants (truncations, random flips, garbage, other formats) run in tests/test_fuzz.py."""
    blob = small["bytes"]
    rng = np.random.default_rng(0)
    cases: list[tuple[str, bytes | dict]] = [("cut_end_record", blob[:-22]), ("cut_half", blob[: len(blob) // 2])]
    raw = _raw(small["path"])
    w = raw["model"]["latents.weight"]
    for k in (0, 7, w.numel() * 4 - 1):  # inside the weights themselves
        b = bytearray(blob); b[_offset_of(blob, w) + k] ^= 0x80; cases.append((f"flip_weight_{k}", bytes(b)))
    cases += [("zip_magic_only", b"PK\x03\x04" + bytes(60)), ("empty_zip", _rezip({})),
              ("appended_junk", blob + rng.bytes(512)), ("doubled", blob + blob)]
    entries = _zip_entries(blob)
    pkl = next(k for k in entries if k.endswith("data.pkl"))
    rec = max((k for k in entries if "/data/" in k), key=lambda k: len(entries[k]))
    cases += [("no_data_pkl", _rezip({k: v for k, v in entries.items() if k != pkl})),
              ("no_tensor_record", _rezip({k: v for k, v in entries.items() if k != rec})),
              ("short_tensor_record", _rezip({**entries, rec: entries[rec][:-4]})),
              ("huge_numel", _rezip({**entries, pkl: _huge_numel(entries[pkl], len(entries[rec]))})),
              ("rezipped_ok", _rezip(entries))]  # a valid file written by another zip writer: loads
    # structurally wrong values, with a correct checksum (only the type checks can refuse them)
    tpl = dict(raw["template"])
    for key, value in [("format", "2"), ("format", True), ("format", None), ("config", []), ("n_shapes", "3"),
                       ("n_shapes", 0), ("n_shapes", 10**12), ("step", -1), ("step", 1.5), ("model", {}),
                       ("model", [1, 2]), ("model", {"latents.weight": [1.0]}), ("template", {"vertices": 1}),
                       ("template", {**tpl, "faces": tpl["faces"] + 10_000}), ("template", "sphere"),
                       ("train_names", "abc"), ("resume", 5), ("provenance", None), ("sha256", 12),
                       ("config", {"model": {"latent_dim": "big"}}), ("config", {"model": {"latent_dim": 10**9}}),
                       ("config", {"no_section": {}}), ("config", {"model": []})]:
        cases.append((f"value_{key}={str(value)[:20]}", {**raw, key: value}))
    for bad in (float("nan"), float("inf"), -float("inf")):
        m = {k: v.clone() for k, v in raw["model"].items()}
        next(iter(m.values())).view(-1)[0] = bad
        cases.append((f"weight_{bad}", {**raw, "model": m}))
    cases.append(("huge_shape", {**raw, "model": {**raw["model"], "latents.weight": torch.zeros(10**6, 16)}}))
    cases.append(("missing_key", {k: v for k, v in raw.items() if k != "n_shapes"}))
    cases.append(("not_a_dict", [raw]))
    return cases


def _huge_numel(pkl: bytes, nbytes: int) -> bytes:
    """data.pkl with the largest storage's element count (a pickle BININT2 or BININT) set to 2**31 - 1."""
    numel = nbytes // 4  # float32
    needle = b"M" + struct.pack("<H", numel) if numel < 2**16 else b"J" + struct.pack("<i", numel)
    assert needle in pkl
    return pkl.replace(needle, b"J" + struct.pack("<i", 2**31 - 1))


def test_fuzz_the_checkpoint_reader(small, tmp_path):
    """Each case ends in one CheckpointError line, or in the original model (never another one)."""
    cases = _fuzz_cases(small)
    assert len(cases) >= 40
    ref = small["model"].state_dict()
    outcomes = {"refused": 0, "valid": 0}
    for i, (name, content) in enumerate(cases):
        path = tmp_path / f"case{i}.pt"
        if isinstance(content, bytes):
            path.write_bytes(content)
        elif isinstance(content, dict) and not name.startswith("value_sha256"):
            _write(content, path)
        else:
            torch.save(content, path)
        try:
            model, _, _ = C.load_model(path)
        except IfmatchError as exc:
            msg = str(exc)
            assert "\n" not in msg and 0 < len(msg) < 600, (name, msg)
            outcomes["refused"] += 1
            continue
        except Exception as exc:  # anything else is a bug of the reader
            pytest.fail(f"case {name}: {type(exc).__name__}: {exc}")
        sd = model.state_dict()
        assert sd.keys() == ref.keys() and all(torch.equal(sd[k], ref[k]) for k in ref), name
        outcomes["valid"] += 1
    # all but the re-zipped file and the two with trailing data are refused
    assert outcomes["refused"] == len(cases) - 3 and outcomes["valid"] == 3, outcomes
