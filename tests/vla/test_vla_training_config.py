import math

import pytest

from aerialvla.kernel.errors import ConfigError
from aerialvla.vla.training_config import TrainConfig, load_config_file, resolve


def test_base_preset_is_the_papers_recipe():
    cfg = resolve({"base": "models/llava"}, base=True)
    assert (cfg.model, cfg.lr, cfg.weight_decay, cfg.warmup, cfg.grad_clip, cfg.batch_size, cfg.epochs) == \
        ("base", 2e-4, 0.03, 0.05, 1.0, 64, 5.0)
    assert (cfg.lora_r, cfg.lora_alpha, cfg.lora_dropout) == (64, 128, 0.05)
    assert cfg.lora_modules == ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")
    assert (cfg.repeat_turn, cfg.repeat_land, cfg.turn_dpsi_weight) == (1, 1, 1.0)
    assert cfg.accumulation == 8


def test_compact_defaults_and_integer_floats():
    cfg = resolve({"epochs": 2, "lr": 1})
    assert cfg.epochs == 2.0 and isinstance(cfg.epochs, float) and cfg.lr == 1.0
    assert (cfg.weight_decay, cfg.warmup, cfg.grad_clip, cfg.accumulation) == (0.03, 0.05, 1.0, 1)
    assert cfg.cached_features and not resolve({"tower": "siglip"}).cached_features


@pytest.mark.parametrize("overrides, message", [
    ({"epoch": 3}, "unknown training config key"),
    ({"batch_size": "64"}, "'batch_size' must be int"),
    ({"batch_size": True}, "'batch_size' must be int"),
    ({"lr": "fast"}, "'lr' must be float"),
    ({"lora_modules": "q_proj"}, "must be a list of strings"),
    ({"batch_size": 64, "micro_batch_size": 48}, "multiple of micro_batch_size"),
    ({"model": "base"}, "needs the base checkpoint folder"),
    ({"tower": "resnet"}, "tower must be"),
    ({"val_fraction": 1.0}, "val_fraction"),
    ({"repeat_turn": 0}, "repeat_turn must be at least 1"),
    ({"minutes": 0.0}, "minutes must be a finite number > 0"),
    ({"lr": math.nan}, r"^lr must be a finite number > 0, got nan$"),
    ({"grad_clip": math.inf}, r"^grad_clip must be a finite number > 0, got inf$"),
    ({"weight_decay": -0.1}, r"^weight_decay must be a finite number >= 0, got -0.1$"),
    ({"lora_dropout": 1.0}, r"^lora_dropout must be a finite number in \[0, 1\), got 1.0$"),
    ({"turn_dpsi_weight": math.nan}, "turn_dpsi_weight must be a finite number >= 0"),
    ({"epochs": math.nan, "minutes": 5.0}, "epochs must be a finite number > 0"),
    ({"seed": -1}, r"^seed must be at least 0, got -1$"),
    ({"lm_layers": 0}, r"^lm_layers must be at least 1, got 0$"),
    ({"max_val_frames": 0}, "max_val_frames must be at least 1"),
    ({"lm_heads": 5}, r"^lm_hidden \(192\) must be a multiple of lm_heads \(5\) with an even head size$"),
    ({"lm_heads": 64}, r"lm_hidden \(192\) must be a multiple of lm_heads \(64\)"),  # head size 3
    ({"siglip_heads": 5}, r"^siglip_hidden \(192\) must be a multiple of siglip_heads \(5\)$"),
    ({"tower": "siglip", "siglip_patch": 225}, r"^siglip_patch must be at most 224 \(the image's side\), got 225$"),
])
def test_bad_values_are_config_errors(overrides, message):
    with pytest.raises(ConfigError, match=message):
        resolve(overrides)


def test_identity_ignores_bookkeeping_only():
    a = resolve({})
    assert a.identity() == resolve({"workers": 7, "checkpoint_every": 3, "log_every": 1}).identity()
    assert a.identity() != resolve({"lr": 2e-3}).identity()
    assert a.identity() != resolve({"seed": 1}).identity()


def test_config_files(tmp_path):
    (tmp_path / "a.toml").write_text('epochs = 1.5\nlm_layers = 2\nlora_modules = ["q_proj"]\n')
    cfg = resolve(load_config_file(tmp_path / "a.toml"))
    assert (cfg.epochs, cfg.lm_layers, cfg.lora_modules) == (1.5, 2, ("q_proj",))
    (tmp_path / "b.json").write_text("[1, 2]")
    with pytest.raises(ConfigError, match="must hold a table"):
        load_config_file(tmp_path / "b.json")
    (tmp_path / "c.toml").write_text("epochs = ")
    with pytest.raises(ConfigError, match="does not parse"):
        load_config_file(tmp_path / "c.toml")
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config_file(tmp_path / "missing.toml")
    assert TrainConfig().to_dict()["lora_modules"][0] == "q_proj"
