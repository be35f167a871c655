"""Package data: every file the code reads at run time ships in the wheel (issue #16, class 7).

``.ci/wheel_check`` builds and installs a real wheel; this fast test catches a new data file that
``pyproject.toml``'s package-data globs would leave out.
"""

from __future__ import annotations

import fnmatch
import tomllib
from pathlib import Path

import dm_vo
import matcher
from dm_vo.vo_runner import DEFAULT_CONFIG_FILE
from matcher.config import PRESET_DIR, available_presets, load_preset
from matcher.weights import MANIFEST, read_manifest

ROOT = Path(__file__).resolve().parents[1]


def _shipped(path: Path) -> bool:
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    for package, module in (("matcher", matcher), ("dm_vo", dm_vo)):
        pkg_dir = Path(module.__file__).resolve().parent
        if pkg_dir in path.resolve().parents:
            rel = path.resolve().relative_to(pkg_dir).as_posix()
            return any(fnmatch.fnmatch(rel, g) for g in globs.get(package, []))
    return False


def test_presets_live_inside_the_package_and_ship():
    assert PRESET_DIR.resolve().parent == Path(matcher.__file__).resolve().parent
    names = available_presets()
    assert {"deepmatcher", "deepmatcher-l", "deepmatcher-cpu"} <= set(names)
    for name in names:
        assert _shipped(PRESET_DIR / f"{name}.yaml"), name
        assert load_preset(name).name == name


def test_vo_defaults_weights_and_sample_ship():
    assert _shipped(DEFAULT_CONFIG_FILE)
    assert _shipped(MANIFEST)
    for entry in read_manifest().values():
        if isinstance(entry, dict):
            assert _shipped(MANIFEST.parent / entry["file"])
    assert _shipped(Path(dm_vo.__file__).parent / "data" / "sample.mcap")


def test_a_file_outside_the_globs_is_not_called_shipped():
    assert not _shipped(Path(matcher.__file__).parent / "presets" / "notes.txt")
    assert not _shipped(ROOT / "configs" / "train_cpu.yaml")
