"""Carry files: a run continues on another machine from fp16 EMA weights, its step, EMA count and best score."""

from __future__ import annotations

import json

import pytest
import torch

pytest.importorskip("matcher.model")

from matcher.errors import MatcherError  # noqa: E402
from matcher.train.carry import CARRY_FORMAT, main, read_carry, write_carry  # noqa: E402
from matcher.train.trainer import Trainer, lr_lambda  # noqa: E402
from tests.test_train_trainer import tiny_cfg  # noqa: E402


def _run(tmp_path, steps: int = 4, ema: float = 0.9):
    _, cfg = tiny_cfg(tmp_path, ema_decay=ema)
    torch.manual_seed(0)
    tr = Trainer(cfg, tmp_path / "a")
    tr.fit(max_steps=steps)
    return cfg, tr


def test_carry_keeps_step_ema_weights_in_half_and_is_small(tmp_path):
    cfg, a = _run(tmp_path)
    dst = write_carry(tmp_path / "a" / "last.pt", tmp_path / "carry" / "c.pt")
    ck = read_carry(dst)
    assert ck["format"] == CARRY_FORMAT and ck["step"] == 4 and ck["ema_updates"] == 4
    ema = a.ema.module.state_dict()
    for k, t in ck["weights"].items():
        if t.is_floating_point():
            assert t.dtype == torch.float16
            assert torch.allclose(t.float(), ema[k], atol=2e-3, rtol=2e-3), k
        else:
            assert torch.equal(t, ema[k]), k
    assert dst.stat().st_size < 0.4 * (tmp_path / "a" / "last.pt").stat().st_size
    assert not list((tmp_path / "carry").glob(".*tmp"))


def test_continuation_takes_up_step_weights_and_ramps_lr_again(tmp_path):
    cfg, a = _run(tmp_path)
    dst = write_carry(tmp_path / "a" / "last.pt", tmp_path / "c.pt")
    b = Trainer(cfg, tmp_path / "b", carry=dst)
    assert b.step == 4 and b.rewarm_from == 4 and b.ema.updates == 4
    carried = read_carry(dst)["weights"]
    for k, v in b.model.state_dict().items():
        assert torch.equal(v, carried[k].to(v.dtype)), k
    assert len(b.opt.state) == 0  # fresh AdamW moments
    base = cfg.optim.lr
    full = lr_lambda(cfg)(4)
    assert b.opt.param_groups[0]["lr"] == pytest.approx(base * full * cfg.optim.warmup_start)
    b.fit(max_steps=6)
    assert b.step == 6
    recs = [json.loads(x) for x in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs if r["type"] == "train"] == [5, 6]
    # the ramp survives an exact resume of the continued run
    c = Trainer(cfg, tmp_path / "b", resume=True)
    assert c.rewarm_from == 4
    n = cfg.optim.carry_warmup_steps
    ramp = cfg.optim.warmup_start + (1 - cfg.optim.warmup_start) * 2 / n
    assert c.opt.param_groups[0]["lr"] == pytest.approx(base * lr_lambda(cfg)(6) * ramp)
    assert lr_lambda(cfg, 4)(4 + n) == lr_lambda(cfg)(4 + n)


def test_carry_of_another_preset_or_file_is_a_clear_error(tmp_path):
    cfg, _ = _run(tmp_path, steps=1)
    dst = write_carry(tmp_path / "a" / "last.pt", tmp_path / "c.pt")
    _, other = tiny_cfg(tmp_path / "o", model={"overrides": {"fine_units": 2}})
    with pytest.raises(MatcherError, match="carry of preset"):
        Trainer(other, tmp_path / "b", carry=dst)
    with pytest.raises(MatcherError, match="not a carry file"):
        Trainer(cfg, tmp_path / "b", carry=tmp_path / "a" / "last.pt")
    with pytest.raises(MatcherError, match="pick one"):
        Trainer(cfg, tmp_path / "a", resume=True, carry=dst)
    (tmp_path / "bad.pt").write_bytes(b"not a torch file")
    with pytest.raises(MatcherError, match="not a readable carry file"):
        read_carry(tmp_path / "bad.pt")


def test_carry_cli_and_train_cli(tmp_path, capsys):
    from apps.cli import main as cli

    cfg_path, _ = tiny_cfg(tmp_path, ema_decay=0.9)
    assert cli(["train", "--config", str(cfg_path), "--out", str(tmp_path / "a"), "--max-steps", "2"]) == 0
    assert main([str(tmp_path / "a" / "last.pt"), str(tmp_path / "c.pt")]) == 0
    assert "step 2" in capsys.readouterr().out
    assert cli(["train", "--config", str(cfg_path), "--out", str(tmp_path / "b"), "--max-steps", "3",
                "--carry", str(tmp_path / "c.pt")]) == 0
    assert torch.load(tmp_path / "b" / "last.pt", weights_only=True)["step"] == 3
    assert main([str(tmp_path / "missing.pt"), str(tmp_path / "d.pt")]) == 1
    assert "training checkpoint not found" in capsys.readouterr().err
    assert not (tmp_path / "d.pt").exists()
    # an OUT that is not an earlier carry file is refused and kept as it was; an earlier carry is replaced
    (tmp_path / "mine.pt").write_bytes(b"user data")
    assert main([str(tmp_path / "a" / "last.pt"), str(tmp_path / "mine.pt")]) == 1
    assert "is not a carry file" in capsys.readouterr().err
    assert (tmp_path / "mine.pt").read_bytes() == b"user data"
    assert main([str(tmp_path / "a" / "last.pt"), str(tmp_path / "a" / "last.pt")]) == 1
    assert torch.load(tmp_path / "a" / "last.pt", weights_only=True)["format"] == "dm-vo-train-1"
    (tmp_path / "dir").mkdir()
    assert main([str(tmp_path / "a" / "last.pt"), str(tmp_path / "dir")]) == 1
    assert main([str(tmp_path / "a" / "last.pt"), str(tmp_path / "c.pt")]) == 0


def test_committed_carry_files_continue_their_configs():
    from pathlib import Path

    from matcher.train.config import load_train_config

    root = Path(__file__).resolve().parents[1]
    for path in sorted((root / "carry").glob("*.pt")):
        ck = read_carry(path)
        cfg = load_train_config(root / "configs" / f"train_{path.stem}.yaml")
        assert ck["preset"] == cfg.model.preset and 0 < ck["step"] <= cfg.optim.total_steps, path  # a finished run: ==
