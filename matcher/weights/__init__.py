"""Shipped DeepMatcher weights: ``manifest.json`` beside this file maps preset -> {"file", "sha256"[, "inference"]}.

``"inference"`` holds MatcherConfig inference settings measured best for those weights (e.g. the refinement passes,
docs/matcher.md); ``load_model`` applies them under the caller's overrides, so weights need no re-export for them.

``"default_preset"`` names the best shipped model (what ``load_model()`` gives); it falls back to deepmatcher-cpu.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from matcher.errors import MatcherError
from matcher.fileio import write_atomic

WEIGHTS_DIR = Path(__file__).resolve().parent
MANIFEST = WEIGHTS_DIR / "manifest.json"
FALLBACK_PRESET = "deepmatcher-cpu"


def read_manifest(path: Path = MANIFEST) -> dict:
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise MatcherError(f"{path}: unreadable weights manifest ({type(e).__name__}); restore it from git") from None
    if not isinstance(data, dict):
        raise MatcherError(f"{path}: weights manifest must be a JSON object")
    return data


def default_preset(path: Path = MANIFEST) -> str:
    return str(read_manifest(path).get("default_preset") or FALLBACK_PRESET)


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def shipped_weights(preset: str, path: Path = MANIFEST) -> Path | None:
    """The verified weights file shipped for ``preset``, or None if none is shipped yet."""
    entry = read_manifest(path).get(preset)
    if not entry:
        return None
    if not isinstance(entry, dict) or "file" not in entry or "sha256" not in entry:
        raise MatcherError(f"{path}: entry '{preset}' needs 'file' and 'sha256'")
    file = path.parent / entry["file"]
    if not file.is_file():
        raise MatcherError(f"{file}: weights listed in the manifest for '{preset}' are missing; reinstall dm-vo")
    digest = sha256_file(file)
    if digest != entry["sha256"]:
        raise MatcherError(f"{file}: sha256 {digest[:12]}... does not match the manifest; the file is corrupt or was replaced")
    return file


def shipped_inference(preset: str, path: Path = MANIFEST) -> dict:
    """The manifest's inference settings for the weights shipped for ``preset`` ({} if none)."""
    entry = read_manifest(path).get(preset) or {}
    inference = entry.get("inference", {}) if isinstance(entry, dict) else {}
    if not isinstance(inference, dict):
        raise MatcherError(f"{path}: entry '{preset}': 'inference' must be an object of MatcherConfig settings")
    return dict(inference)


def shipped_inference_for_file(file: str | os.PathLike, path: Path = MANIFEST) -> tuple[str, dict] | None:
    """(preset, inference settings) of the manifest entry whose sha256 is ``file``'s (a copy anywhere counts), or
    None when ``file`` is not shipped weights (a training checkpoint or a candidate export)."""
    data = read_manifest(path)
    entries = {k: v for k, v in data.items() if isinstance(v, dict) and "sha256" in v}
    if not entries or not Path(file).is_file():
        return None
    digest = sha256_file(Path(file))
    for preset, entry in entries.items():
        if entry["sha256"] == digest:
            return preset, shipped_inference(preset, path)
    return None


def register_weights(preset: str, file: str | os.PathLike, make_default: bool = False, path: Path = MANIFEST,
                     inference: dict | None = None) -> dict:
    """Add (or replace) the manifest entry for ``preset`` -> ``file`` (a file inside this folder); atomic write.

    ``inference``: settings to apply when the file is loaded as shipped weights (none = the file's own config).
    """
    file = Path(file).resolve()
    if file.parent != path.parent.resolve():
        raise MatcherError(f"{file}: shipped weights must live in {path.parent}")
    data = read_manifest(path)
    data[preset] = {"file": file.name, "sha256": sha256_file(file)}
    if inference:
        data[preset]["inference"] = dict(inference)
    if make_default:
        data["default_preset"] = preset
    write_atomic(path, lambda tmp: Path(tmp).write_text(json.dumps(data, indent=2, sort_keys=True) + "\n"))
    return data
