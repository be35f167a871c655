"""MatcherConfig / preset loading (matcher/config.py): malformed presets are one-line MatcherErrors (found by
tests/test_fuzz_config.py); a good preset file loads."""

from __future__ import annotations

import pytest

from matcher.config import MatcherConfig, load_preset
from matcher.errors import MatcherError


def test_preset_file_loads(tmp_path):
    p = tmp_path / "tiny.yaml"
    p.write_text("num_units: 2\nresolution: [320, 240]\n")
    cfg = load_preset(p)
    assert (cfg.name, cfg.num_units, cfg.resolution) == ("tiny", 2, (320, 240))


@pytest.mark.parametrize("text, match", [
    ("ftm_kernels: []\n", "ftm_kernels needs at least one"),  # before: ZeroDivisionError
    ("1: 2\n", "unknown key\\(s\\) 1"),  # before: TypeError in the message's join
    ('"a\\nb": 1\n', "unknown key\\(s\\) a\\\\nb"),  # before: a two-line message
    ("backbone_widths: [.inf, 2, 3]\n", "infinity"),  # before: OverflowError (int(inf))
])
def test_malformed_presets(tmp_path, text, match):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(MatcherError, match=match) as e:
        load_preset(p)
    assert "\n" not in str(e.value)


def test_binary_preset(tmp_path):
    p = tmp_path / "bin.yaml"
    p.write_bytes(b"\x80\xff\x00")  # before: UnicodeDecodeError
    with pytest.raises(MatcherError, match="cannot read preset"):
        load_preset(p)
    with pytest.raises(MatcherError):
        MatcherConfig.from_dict({"ftm_kernels": ()})


def test_preset_name_with_a_newline_gives_one_line_errors(tmp_path):
    # Found by the fuzz run at DMVO_FUZZ_SCALE=3: the preset's name went into validate()'s messages unescaped.
    p = tmp_path / "n.yaml"
    p.write_text('name: "a\\nb"\nftm_kernels: []\n')
    with pytest.raises(MatcherError, match=r"matcher config 'a\\nb': ftm_kernels") as e:
        load_preset(p)
    assert "\n" not in str(e.value)
