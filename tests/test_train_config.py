"""matcher.train.config: recipes merged over the defaults by matcher.config_merge (one-line MatcherErrors)."""

from __future__ import annotations

import pytest

from matcher.errors import MatcherError
from matcher.train.config import TrainConfig, load_train_config, parse_set


def _write(tmp_path, text: str):
    p = tmp_path / "train.yaml"
    p.write_text(text)
    return p


def test_recipe_and_overrides_merge_over_the_defaults(tmp_path) -> None:
    p = _write(tmp_path, "data:\n  size: [64, 48]\n  batch_size: 2\n  photos_root: null\n  rgbd:\n    frame_step: 3\n"
                         "optim:\n  lr: 1.0e-3\ntrain:\n  ckpt_every_min: 5\n")
    cfg = load_train_config(p, parse_set(["optim.total_steps=7", "data.mix={homography: 1.0}"]))
    assert cfg.data.size == (64, 48) and isinstance(cfg.data.size, tuple)  # YAML list -> the field's tuple
    assert cfg.data.batch_size == 2 and cfg.data.photos_root is None  # an optional field takes null
    assert cfg.data.rgbd.frame_step == 3 and cfg.data.rgbd.grid == TrainConfig().data.rgbd.grid
    assert cfg.optim.lr == 1e-3 and cfg.optim.total_steps == 7
    assert cfg.train.ckpt_every_min == 5.0 and isinstance(cfg.train.ckpt_every_min, float)
    assert cfg.data.mix == {"homography": 1.0}  # a dict field is replaced, not merged
    assert load_train_config(None) == TrainConfig()


@pytest.mark.parametrize("text, msg", [
    ("optim:\n  lrr: 1\n", r"optim: unknown key\(s\) lrr; valid: "),
    ("data:\n  batch_size: four\n", r"data.batch_size: expected a number, got 'four'"),
    ("data:\n  batch_size: 2.5\n", r"data.batch_size: expected a whole number"),
    ("data:\n  rgbd_roots: work_data/synth\n", r"data.rgbd_roots: expected a list"),
    ("optim: [1, 2]\n", r"optim: expected a mapping"),
    ("optim: {lr: .nan}\n", r"optim.lr: nan must be a number, not NaN"),
    ("a: [\n", r"invalid YAML near line"),
    ("- 1\n", r"expected a mapping of training config options"),
])
def test_bad_recipes_are_one_line_errors(tmp_path, text, msg) -> None:
    with pytest.raises(MatcherError, match=msg) as e:
        load_train_config(_write(tmp_path, text))
    assert "\n" not in str(e.value)


def test_missing_recipe_names_an_example(tmp_path) -> None:
    with pytest.raises(MatcherError, match="no such training config file; see configs/train_cpu.yaml"):
        load_train_config(tmp_path / "nope.yaml")
    with pytest.raises(MatcherError, match="overrides: unknown key"):
        load_train_config(None, {"modle": {}})
