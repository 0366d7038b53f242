"""Config system: defaults <- YAML <- dotted overrides; unknown keys and wrong types are errors."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from cofine.config import (
    apply_overrides,
    as_overrides,
    diff_keys,
    flatten_dict,
    get_dotted,
    load_config,
    merge_dicts,
    to_dict,
)
from cofine.errors import CofineError


@dataclass
class Optim:
    lr: float = 5e-5
    batch_size: int = 4
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])


@dataclass
class Cfg:
    name: str = "x"
    adapter: str | None = None
    optim: Optim = field(default_factory=Optim)
    flag: bool = False


def test_defaults_yaml_and_overrides(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("name: y\noptim:\n  lr: 1.0e-4\n")
    cfg = load_config(Cfg, p, ["optim.batch_size=8", "flag=true", "adapter=runs/a"])
    assert cfg.name == "y"
    assert cfg.optim.lr == pytest.approx(1e-4)
    assert cfg.optim.batch_size == 8
    assert cfg.optim.betas == [0.9, 0.999]
    assert cfg.flag is True and cfg.adapter == "runs/a"
    assert to_dict(cfg)["optim"]["batch_size"] == 8


def test_exponent_without_dot_is_a_float():
    assert load_config(Cfg, None, ["optim.lr=1e-4"]).optim.lr == pytest.approx(1e-4)
    with pytest.raises(CofineError, match="optim.lr.*number"):
        load_config(Cfg, None, ["optim.lr=fast"])


def test_int_is_accepted_for_float_but_not_the_reverse():
    assert load_config(Cfg, None, ["optim.lr=1"]).optim.lr == 1.0
    with pytest.raises(CofineError, match="optim.batch_size.*integer"):
        load_config(Cfg, None, ["optim.batch_size=2.5"])


@pytest.mark.parametrize(
    "override, message",
    [
        ("optim.lrr=1", "unknown config key 'optim.lrr'.*valid keys: batch_size, betas, lr"),
        ("nope=1", "unknown config key 'nope'"),
        ("flag=maybe", "'flag' must be true or false"),
        ("optim=3", "section 'optim.' must be a mapping|'optim' is not a section"),
        ("noequals", "not of the form key=value"),
    ],
)
def test_bad_overrides_name_the_key(override, message):
    with pytest.raises(CofineError, match=message):
        load_config(Cfg, None, [override])


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(CofineError, match="does not exist"):
        load_config(Cfg, tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(CofineError, match="not valid YAML"):
        load_config(Cfg, bad)


def test_apply_overrides_builds_nested_sections():
    d = apply_overrides({}, ["a.b.c=3", "a.d=hello"])
    assert d == {"a": {"b": {"c": 3}, "d": "hello"}}


def test_diff_keys_and_merge_dicts():
    assert diff_keys({"a": {"b": 1, "c": 2}}, {"a": {"b": 1, "c": 3}, "d": 0}) == ["a.c", "d"]
    assert diff_keys({"a": None}, {}) == ["a"] and diff_keys({"a": None}, {}, missing_is_none=True) == []
    assert diff_keys({"a": {"b": 1}}, {}, missing_is_none=True) == ["a"]  # a section against nothing
    assert diff_keys({"a": {"b": 1}, "c": 1}, {"a": {"b": 2}, "c": 2}, ignore=("a.b",)) == ["c"]
    assert diff_keys({"lr": 1}, {"lr": 2}, "train.") == ["train.lr"]
    base = {"a": {"b": 1, "c": 2}, "d": 0}
    assert merge_dicts(base, {"a": {"c": 3}, "e": 1}) == {"a": {"b": 1, "c": 3}, "d": 0, "e": 1}
    assert base == {"a": {"b": 1, "c": 2}, "d": 0}


def test_load_config_normalise_runs_after_yaml_and_after_overrides(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("nom: y\n")
    seen = []

    def normalise(data: dict) -> dict:
        seen.append(dict(data))
        if "nom" in data:
            data["name"] = data.pop("nom")
        return data

    cfg = load_config(Cfg, p, ["nom=z", "optim.lr=1e-3"], normalise=normalise)
    assert cfg.name == "z" and cfg.optim.lr == pytest.approx(1e-3) and len(seen) == 2
    with pytest.raises(CofineError, match="see configs/train/"):
        load_config(Cfg, tmp_path / "none.yaml", where="configs/train/")


def test_flatten_as_overrides_and_apply_round_trip():
    nested = {"optim": {"lr": 3e-4, "schedule": "cosine"}, "lora.targets": ["q_proj", "v_proj"], "init": None,
              "empty": {}, "flag": True, "name": "a b: c"}
    flat = flatten_dict(nested)
    assert flat == {"optim.lr": 3e-4, "optim.schedule": "cosine", "lora.targets": ["q_proj", "v_proj"],
                    "init": None, "empty": {}, "flag": True, "name": "a b: c"}
    back = apply_overrides({}, as_overrides(flat))
    assert flatten_dict(back) == flat


def test_get_dotted_reads_nested_and_dotted_keys():
    d = {"lora": {"top_layers": 4}, "optim.lr": 1e-3, "x": 5}
    assert get_dotted(d, "lora.top_layers") == 4
    assert get_dotted(d, "optim.lr") == 1e-3
    assert get_dotted(d, "lora.r") is None
    assert get_dotted(d, "x.y", "<unset>") == "<unset>"  # a value, not a section
