"""``include:`` in config YAML files: the included file is the base, the including file's keys override it."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from cofine.config import load_config, read_config_file
from cofine.errors import CofineError


@dataclass
class Optim:
    lr: float = 5e-5
    batch_size: int = 4
    schedule: str = "constant"


@dataclass
class Cfg:
    name: str = "x"
    style: str = "paper"
    optim: Optim = field(default_factory=Optim)
    train: dict = field(default_factory=dict)


def test_including_file_overrides_the_included_one_section_by_section(tmp_path):
    (tmp_path / "base.yaml").write_text(
        "style: focus\noptim:\n  lr: 3.0e-4\n  batch_size: 8\n"
        "train:\n  lora: {top_layers: 4, targets: [q_proj]}\n  curriculum: null\n"
    )
    (tmp_path / "top.yaml").write_text(
        "include: base.yaml\nname: top\noptim:\n  batch_size: 16\ntrain:\n  lora: {targets: [v_proj]}\n"
    )
    assert read_config_file(tmp_path / "top.yaml") == {
        "style": "focus",
        "name": "top",
        "optim": {"lr": 3.0e-4, "batch_size": 16},
        "train": {"lora": {"top_layers": 4, "targets": ["v_proj"]}, "curriculum": None},
    }
    cfg = load_config(Cfg, tmp_path / "top.yaml", ["optim.lr=1e-3"])  # overrides come last
    assert (cfg.name, cfg.style, cfg.optim.lr, cfg.optim.batch_size) == ("top", "focus", 1e-3, 16)
    assert cfg.optim.schedule == "constant"  # neither file sets it: the dataclass default


def test_a_list_of_includes_merges_in_order_and_an_included_file_may_include(tmp_path):
    (tmp_path / "a.yaml").write_text("name: a\nstyle: compact\n")
    (tmp_path / "b.yaml").write_text("include: a.yaml\nname: b\n")
    (tmp_path / "c.yaml").write_text("optim: {lr: 0.5}\nname: c\n")
    (tmp_path / "top.yaml").write_text("include: [b.yaml, c.yaml]\n")
    assert read_config_file(tmp_path / "top.yaml") == {"name": "c", "style": "compact", "optim": {"lr": 0.5}}


def test_relative_include_is_resolved_from_the_including_files_folder(tmp_path, monkeypatch):
    (tmp_path / "base").mkdir()
    (tmp_path / "presets").mkdir()
    (tmp_path / "base" / "common.yaml").write_text("style: focus\n")
    (tmp_path / "base" / "recipe.yaml").write_text("include: common.yaml\noptim: {lr: 0.25}\n")
    (tmp_path / "presets" / "p.yaml").write_text("include: ../base/recipe.yaml\nname: p\n")
    monkeypatch.chdir(tmp_path / "base")  # not the including file's folder: must not matter
    cfg = load_config(Cfg, tmp_path / "presets" / "p.yaml")
    assert (cfg.name, cfg.style, cfg.optim.lr) == ("p", "focus", 0.25)


def test_missing_included_file_names_both_files(tmp_path):
    top = tmp_path / "top.yaml"
    top.write_text("include: nosuch.yaml\nname: t\n")
    with pytest.raises(CofineError, match=r"top\.yaml: included file nosuch\.yaml \(.*nosuch\.yaml\) does not exist"):
        load_config(Cfg, top)


def test_include_cycle_is_an_error_naming_the_files(tmp_path):
    (tmp_path / "a.yaml").write_text("include: b.yaml\n")
    (tmp_path / "b.yaml").write_text("include: a.yaml\n")
    with pytest.raises(CofineError, match=r"include cycle .*a\.yaml -> .*b\.yaml -> .*a\.yaml"):
        load_config(Cfg, tmp_path / "a.yaml")
    (tmp_path / "self.yaml").write_text("include: self.yaml\n")
    with pytest.raises(CofineError, match=r"include cycle .*self\.yaml -> .*self\.yaml"):
        read_config_file(tmp_path / "self.yaml")


@pytest.mark.parametrize("value", ["[]", "3", "{a: b}", "['']"])
def test_include_must_name_files(tmp_path, value):
    p = tmp_path / "c.yaml"
    p.write_text(f"include: {value}\n")
    with pytest.raises(CofineError, match="'include' must be a file path or a list of file paths"):
        load_config(Cfg, p)


def test_presets_that_include_the_cpu_recipe_resolve_to_their_own_values():
    from cofine.experiments import load_experiment_config

    for name, epochs in (("quick", 6), ("cpu", 2)):
        cfg = load_experiment_config(name)
        assert cfg.style == "focus" and cfg.train["lora"]["top_layers"] == 4
        assert cfg.train["optim"]["lr"] == 3e-4 and cfg.train["optim"]["epochs"] == epochs
