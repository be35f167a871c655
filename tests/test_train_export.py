"""Export of a training checkpoint to shipped weights (fp16, checkpoint format 1, sha256 manifest)."""

from __future__ import annotations

import json

import pytest
import torch

pytest.importorskip("matcher.checkpoint")

from matcher.checkpoint import load_checkpoint  # noqa: E402
from matcher.train.export import export, load_any, main  # noqa: E402
from matcher.weights import sha256_file  # noqa: E402
from tests.test_train_trainer import tiny_cfg  # noqa: E402
from matcher.train.trainer import Trainer  # noqa: E402


def test_export_half_precision_manifest_and_reload(tmp_path):
    _, cfg = tiny_cfg(tmp_path)
    torch.manual_seed(0)
    tr = Trainer(cfg, tmp_path / "run")
    tr.best_score, tr.best_step = 0.5, 0
    ck_path = tr.save("best.pt")
    wdir = tmp_path / "weights"
    wdir.mkdir()
    out, digest = export(ck_path, name="tiny-v1", weights_dir=wdir)
    man = json.loads((wdir / "manifest.json").read_text())
    assert man["deepmatcher"] == {"file": "tiny-v1.pt", "sha256": digest} and man["default_preset"] == "deepmatcher"
    assert sha256_file(out) == digest
    ck = load_checkpoint(out)
    assert all(v.dtype == torch.float16 for v in ck["state_dict"].values() if v.is_floating_point())
    assert ck["meta"]["train_step"] == 0
    net = load_any(out)
    ref = load_any(ck_path)
    for k, v in ref.state_dict().items():
        w = net.state_dict()[k]
        if v.is_floating_point():
            assert torch.allclose(v, w.float(), rtol=1e-2, atol=1e-3), k
    assert main([str(tmp_path / "nope.pt")]) == 1


def test_export_ships_the_ema_weights(tmp_path):
    _, cfg = tiny_cfg(tmp_path, ema_decay=0.5)
    torch.manual_seed(0)
    tr = Trainer(cfg, tmp_path / "run")
    tr.fit(max_steps=2)
    wdir = tmp_path / "weights"
    wdir.mkdir()
    out, _ = export(tmp_path / "run" / "last.pt", name="tiny-ema", weights_dir=wdir)
    assert load_checkpoint(out)["meta"]["ema"] is True
    net = load_any(out).state_dict()
    ema, raw = tr.ema.module.state_dict(), tr.model.state_dict()
    fl = [k for k in ema if ema[k].is_floating_point() and not torch.allclose(ema[k], raw[k], atol=1e-2)]
    assert fl, "two steps at lr 1e-3 should move some weights off their EMA"
    for k in fl:
        assert torch.allclose(net[k].float(), ema[k], rtol=1e-2, atol=1e-3), k


def test_export_keeps_the_presets_inference_settings(tmp_path):
    _, cfg = tiny_cfg(tmp_path)
    torch.manual_seed(0)
    ck_path = Trainer(cfg, tmp_path / "run").save("best.pt")
    wdir = tmp_path / "weights"
    wdir.mkdir()
    export(ck_path, name="tiny-v1", weights_dir=wdir)
    man = json.loads((wdir / "manifest.json").read_text())
    man["deepmatcher"]["inference"] = {"fine_passes": 2}
    (wdir / "manifest.json").write_text(json.dumps(man))
    export(ck_path, name="tiny-v2", weights_dir=wdir)
    entry = json.loads((wdir / "manifest.json").read_text())["deepmatcher"]
    assert entry["file"] == "tiny-v2.pt" and entry["inference"] == {"fine_passes": 2}
    export(ck_path, name="tiny-v3", weights_dir=wdir, keep_inference=False)
    assert "inference" not in json.loads((wdir / "manifest.json").read_text())["deepmatcher"]
