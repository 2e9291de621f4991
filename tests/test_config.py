"""Tests of ifmatch.config: presets, strict overrides, dict/JSON round trips, hashing."""

import dataclasses
import json
import os

import pytest

from ifmatch.config import (
    LOSS_WEIGHTS, PRESETS, Config, InferConfig, LossConfig, ModelConfig, TrainConfig, apply_overrides,
    config_hash, default_preset_name, from_dict, get_preset, load_config, loss_preset, save_config, to_dict,
)
from ifmatch.errors import InputError


def test_defaults_are_the_paper():
    c = Config()
    assert c.model.latent_dim == 512 and c.model.sdf_hidden == 256 and c.model.hyper_hidden == 256
    assert c.model.dropout == 0.2 and c.model.omega_0 == 30.0 and c.model.def_activation == "relu"
    assert c.model.test_time_dropout is False and c.model.use_sdfnet is True
    assert (c.loss.sdf, c.loss.surf, c.loss.sdr, c.loss.smooth, c.loss.vol) == (1, 500, 50, 5, 20)
    assert (c.loss.sdf_value, c.loss.sdf_offsurface, c.loss.sdf_normal, c.loss.sdf_eikonal) == (3e3, 1e2, 1e2, 5e1)
    assert c.loss.sdr_kernel == "multiquadric" and c.loss.sdr_eta == 0.1 and c.loss.sdr_k == 8
    assert c.loss.volume_form == "deformation" and c.loss.surf_squared is False and c.loss.sdr_surface == 0
    assert (c.train.batch_size, c.train.epochs, c.train.lr) == (20, 30, 1e-4)
    assert c.data.n_surface == 4000 and c.data.n_sdr == 8000
    assert get_preset("paper") == c


def test_presets_exist_and_are_ordered_by_size():
    assert set(PRESETS) == {"quick", "cpu", "paper"}
    q, c, p = (get_preset(n) for n in ("quick", "cpu", "paper"))
    assert q.name == "quick" and c.name == "cpu" and p.name == "paper"
    assert q.model.latent_dim < c.model.latent_dim < p.model.latent_dim
    assert q.model.hyper_hidden < p.model.hyper_hidden and c.model.hyper_hidden <= 64
    assert q.data.topology == c.data.topology == "notoes_collapse10pc"
    assert p.data.topology == "anny-noeyes-notongue"
    with pytest.raises(InputError, match="unknown preset"):
        get_preset("huge")


def test_default_preset_name_follows_mode(monkeypatch):
    monkeypatch.setenv("IFMATCH_MODE", "quick")
    assert default_preset_name() == "quick"
    monkeypatch.setenv("IFMATCH_MODE", "full")
    assert default_preset_name() == "cpu"


def test_configs_are_frozen():
    c = get_preset("cpu")
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.model.latent_dim = 3  # type: ignore[misc]


def test_loss_presets():
    assert loss_preset("paper") == LossConfig()
    u = loss_preset("upstream")
    assert (u.surf, u.vol, u.sdr, u.sdf_offsurface, u.latent) == (5e3, 0.1, 2e2, 5e2, 1e6 / 256)
    assert u.sdr_kernel == "linear" and u.volume_form == "displacement" and u.surf_squared is True
    assert u.sdr_surface == 2e2 and u.sdr_surface_eta == 0.5 and u.sdr_eta == 0.1
    assert set(LOSS_WEIGHTS["paper"]) == set(LOSS_WEIGHTS["upstream"]) == {f.name for f in dataclasses.fields(LossConfig)}
    with pytest.raises(InputError):
        loss_preset("nope")


def test_overrides_parse_by_type():
    c = apply_overrides(get_preset("cpu"), ["loss.sdr=0", "model.latent_dim=64", "train.lr=3e-4",
                                            "model.def_activation=sine", "model.use_sdfnet=false",
                                            "train.max_steps=none", "train.lr_latent=null", "infer.rotation_search=1",
                                            "name=my_ablation"])
    assert c.loss.sdr == 0.0 and isinstance(c.loss.sdr, float)
    assert c.model.latent_dim == 64 and isinstance(c.model.latent_dim, int)
    assert c.train.lr == 3e-4 and c.model.def_activation == "sine" and c.model.use_sdfnet is False
    assert c.train.max_steps is None and c.train.lr_latent is None and c.infer.rotation_search is True
    assert c.name == "my_ablation"
    # the rest is untouched, the original too
    assert c.model.sdf_hidden == get_preset("cpu").model.sdf_hidden
    assert get_preset("cpu").loss.sdr == 50.0
    assert apply_overrides(get_preset("cpu"), []) == get_preset("cpu")


@pytest.mark.parametrize("item, key", [
    ("loss.foo=1", "loss.foo"),
    ("optim.lr=1", "optim"),
    ("model.latent_dim=1.5", "model.latent_dim"),
    ("model.latent_dim=none", "model.latent_dim"),
    ("model.use_sdfnet=yes", "model.use_sdfnet"),
    ("train.lr=fast", "train.lr"),
    ("train.lr=nan", "train.lr"),
    ("model.def_activation=tanh", "model.def_activation"),
    ("loss.sdr_kernel=gauss", "loss.sdr_kernel"),
    ("infer.init=random", "infer.init"),
    ("model.dropout=1.0", "model.dropout"),
    ("train.batch_size=0", "train.batch_size"),
    ("loss.sdr=-1", "loss.sdr"),
    ("infer.chamfer_trim=1", "infer.chamfer_trim"),
    ("infer.outlier_threshold=0", "infer.outlier_threshold"),
])
def test_bad_overrides_name_the_key(item, key):
    with pytest.raises(InputError) as e:
        apply_overrides(get_preset("quick"), [item])
    msg = str(e.value)
    assert key in msg and "\n" not in msg


@pytest.mark.parametrize("item", ["loss.sdr", "sdr=1", "a.b.c=1"])
def test_malformed_overrides(item):
    with pytest.raises(InputError):
        apply_overrides(get_preset("quick"), [item])
    with pytest.raises(InputError):
        apply_overrides(get_preset("quick"), "loss.sdr=0")  # one string, not a list


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_dict_round_trip(name):
    c = get_preset(name)
    d = to_dict(c)
    json.dumps(d)  # JSON-ready
    assert from_dict(json.loads(json.dumps(d))) == c


def test_from_dict_is_strict():
    d = to_dict(get_preset("quick"))
    bad = json.loads(json.dumps(d)); bad["model"]["latent_dimm"] = 3
    with pytest.raises(InputError, match="model.latent_dimm"):
        from_dict(bad)
    bad = json.loads(json.dumps(d)); bad["extra"] = {}
    with pytest.raises(InputError, match="extra"):
        from_dict(bad)
    bad = json.loads(json.dumps(d)); bad["model"]["use_sdfnet"] = 1
    with pytest.raises(InputError, match="model.use_sdfnet"):
        from_dict(bad)
    bad = json.loads(json.dumps(d)); bad["model"]["latent_dim"] = 16.0
    with pytest.raises(InputError, match="model.latent_dim"):
        from_dict(bad)
    bad = json.loads(json.dumps(d)); bad["train"]["batch_size"] = True
    with pytest.raises(InputError, match="train.batch_size"):
        from_dict(bad)
    ok = json.loads(json.dumps(d)); ok["loss"]["surf"] = 500  # an int for a float field is fine
    c = from_dict(ok)
    assert c.loss.surf == 500.0 and isinstance(c.loss.surf, float)


def test_from_dict_fills_missing_fields_with_defaults():
    """A config (or checkpoint) written before a field existed loads with that field's default."""
    d = to_dict(get_preset("quick"))
    old = json.loads(json.dumps(d)); del old["loss"]["sdr"]; del old["model"]["test_time_dropout"]
    c = from_dict(old)
    assert c.loss.sdr == LossConfig().sdr and c.model.test_time_dropout is ModelConfig().test_time_dropout
    assert c.loss.surf == get_preset("quick").loss.surf  # the fields that are there are kept
    old = json.loads(json.dumps(d)); del old["infer"]; del old["name"]
    c = from_dict(old)
    assert c.infer == InferConfig() and c.name == Config().name and c.model == get_preset("quick").model
    assert from_dict({}) == Config()


def test_hash_is_stable_and_sensitive():
    a, b = get_preset("cpu"), get_preset("cpu")
    assert config_hash(a) == config_hash(b) and len(config_hash(a)) == 12
    assert config_hash(a) != config_hash(apply_overrides(a, ["loss.sdr=0"]))
    assert config_hash(a) == config_hash(dataclasses.replace(a, name="other"))  # the name is a label
    # restricting to model sections ignores training/inference budgets
    c = apply_overrides(a, ["train.max_minutes=5", "infer.stage2_steps=3"])
    assert config_hash(c) != config_hash(a)
    assert config_hash(c, ("data", "model", "loss")) == config_hash(a, ("data", "model", "loss"))
    with pytest.raises(InputError):
        config_hash(a, ("modell",))


def test_save_load(tmp_path):
    c = apply_overrides(get_preset("cpu"), ["model.def_activation=sine", "train.max_steps=7"])
    p = save_config(tmp_path / "run" / "config.json", c)
    assert load_config(p) == c
    assert not [f for f in p.parent.iterdir() if f.name.endswith(".tmp")]
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_config(tmp_path / "broken.json")
    with pytest.raises(InputError, match="cannot read"):
        load_config(tmp_path / "missing.json")


def test_section_validation_direct():
    with pytest.raises(InputError, match="model.def_activation"):
        ModelConfig(def_activation="elu")
    with pytest.raises(InputError, match="train.lr"):
        TrainConfig(lr=0.0)
    with pytest.raises(InputError, match="infer.n_points"):
        InferConfig(n_points=0)


def test_parse_value_is_strict_and_reads_lists():
    from typing import Optional, Sequence

    from ifmatch.config import parse_value

    assert parse_value("a.b", "0.5", float) == 0.5 and parse_value("a.b", "none", Optional[int]) is None
    assert parse_value("a.b", "[160,120]", Sequence[int]) == [160, 120]
    assert parse_value("a.b", "1, 2.5", tuple[float, ...]) == [1.0, 2.5]
    assert parse_value("a.b", "null", Sequence[int] | None) is None
    for text, tp in [("abc", float), ("1.5", int), ("[1,]", Sequence[int]), ("[a]", Sequence[int]), ("inf", float)]:
        with pytest.raises(InputError, match="a.b must be"):
            parse_value("a.b", text, tp)


def test_save_config_is_an_atomic_write(tmp_path, monkeypatch):
    import ifmatch.config as config_module

    calls = []
    real = config_module.atomic_write
    monkeypatch.setattr(config_module, "atomic_write", lambda p, w: calls.append(p) or real(p, w))
    p = save_config(tmp_path / "c.json", get_preset("quick"))
    assert calls == [p] and load_config(p) == get_preset("quick")
    assert sorted(os.listdir(tmp_path)) == ["c.json"]


def test_map_refine_settings_are_checked_and_hash_neutral_when_off():
    a = get_preset("cpu")
    assert a.infer.map_refine == "none"  # the paper's map by default
    # at their defaults the settings are left out of the hash (hashes from before them stay as they were)
    from ifmatch.config import HASH_NEUTRAL

    for k in ("map_refine", "zoomout_k_init", "zoomout_k_final", "zoomout_samples", "zoomout_max_boundary"):
        assert HASH_NEUTRAL[("infer", k)] == getattr(a.infer, k)
    assert config_hash(apply_overrides(a, ["infer.map_refine=zoomout"])) != config_hash(a)
    for bad, match in (("infer.map_refine=icp", "map_refine"), ("infer.zoomout_k_init=0", "zoomout_k_init"),
                       ("infer.zoomout_k_final=10", "zoomout_k_final"),
                       ("infer.zoomout_samples=100", "zoomout_samples"),
                       ("infer.zoomout_max_boundary=-1", "zoomout_max_boundary")):
        with pytest.raises(InputError, match=match):
            apply_overrides(a, [bad])
