"""Trainer: one step lowers the loss, exact resume, DDP (gloo, 2 processes) = one process, CLI smoke test.

A tiny DeepMatcher (narrow widths, one unit) on 64×48 homography pairs of generated textures keeps this fast.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml

pytest.importorskip("matcher.model")

from matcher.train.config import load_train_config  # noqa: E402
from matcher.train.step import TrainStep, collate  # noqa: E402
from matcher.train.trainer import Trainer, build_data, build_model  # noqa: E402

TINY = {"stem_dim": 8, "backbone_widths": [8, 16, 32], "coarse_dim": 32, "fine_dim": 16, "num_units": 1,
        "fine_units": 1, "fine_head_dim": 32}


def _photos(d: Path, n: int = 6) -> Path:
    rng = np.random.default_rng(0)
    d.mkdir(parents=True, exist_ok=True)
    for k in range(n):
        img = rng.integers(0, 255, (96, 128)).astype(np.uint8)
        img = cv2.GaussianBlur(img, (0, 0), 1.5)
        cv2.rectangle(img, (10 + 5 * k, 20), (60, 70 - 3 * k), 255, -1)
        cv2.imwrite(str(d / f"p{k}.png"), img)
    return d


def tiny_cfg(tmp_path: Path, model: dict | None = None, **train):
    d = {
        "model": {"preset": "deepmatcher", **(model or {}), "overrides": {**TINY, **(model or {}).get("overrides", {})}},
        "data": {"size": [64, 48], "batch_size": 2, "photos_root": str(_photos(tmp_path / "photos")),
                 "val_fraction": 0.0, "mix": {"homography": 1.0}},
        "optim": {"lr": 1e-3, "warmup_steps": 2, "total_steps": 50},
        "train": {"device": "cpu", "amp": "none", "threads": 1, "val_every": 1000, "val_pairs": 2, "log_every": 1,
                  "fine_pad_min": 8, "plot": False, **train},
    }
    p = tmp_path / "train.yaml"
    p.write_text(yaml.safe_dump(d))
    return p, load_train_config(p)


def test_one_step_lowers_loss_on_fixed_batch(tmp_path):
    _, cfg = tiny_cfg(tmp_path)
    torch.manual_seed(0)
    tr = Trainer(cfg, tmp_path / "run")
    mix, _ = build_data(cfg, log=lambda s: None)
    batch = mix.batch(0, 0, 1, 2)

    def loss():
        tr.model.train()
        with torch.no_grad():
            return float(tr.step_mod(batch, torch.Generator().manual_seed(1))["loss"])

    tr.sched = torch.optim.lr_scheduler.LambdaLR(tr.opt, lambda s: 1.0)
    before = loss()
    for _ in range(3):
        tr.step_mod.train()
        tr.opt.zero_grad()
        out = tr.step_mod(batch, torch.Generator().manual_seed(1))
        out["loss"].backward()
        tr.opt.step()
    assert loss() < before


def test_frozen_modules_keep_weights_and_batchnorm_statistics(tmp_path):
    _, cfg = tiny_cfg(tmp_path, model={"freeze": ["backbone", "ftm", "coarse_stack"]})
    tr = Trainer(cfg, tmp_path / "run")
    mix, _ = build_data(cfg, log=lambda s: None)
    before = {k: v.clone() for k, v in tr.model.state_dict().items()}
    for step in range(2):
        tr.train_step(mix.batch(step, 0, 1, 2))
    after = tr.model.state_dict()
    frozen = [k for k in before if k.split(".")[0] in ("backbone", "ftm", "coarse_stack")]
    assert any("running_mean" in k for k in frozen)
    assert all(torch.equal(before[k], after[k]) for k in frozen)
    assert not all(torch.equal(before[k], after[k]) for k in before if k.startswith("fine_head."))


def test_unknown_frozen_module_is_a_clear_error(tmp_path):
    from matcher.errors import MatcherError

    _, cfg = tiny_cfg(tmp_path, model={"freeze": ["backbone", "decoder"]})
    with pytest.raises(MatcherError, match="model.freeze: unknown module.*decoder"):
        Trainer(cfg, tmp_path / "run")


def test_refinement_passes_and_reverse_direction_are_trained(tmp_path):
    # the coarse stage frozen, as configs/train_cpu_refine.yaml has it: the same fine samples every step
    _, cfg = tiny_cfg(tmp_path, model={"overrides": {"fine_passes": 2, "symmetric_fine": True},
                                       "freeze": ["backbone", "ftm", "coarse_stack"]})
    tr = Trainer(cfg, tmp_path / "run")
    assert tr.step_mod.refine_passes == 1 and tr.step_mod.symmetric_fine
    mix, _ = build_data(cfg, log=lambda s: None)
    batch = mix.batch(0, 0, 1, 2)
    tr.sched = torch.optim.lr_scheduler.LambdaLR(tr.opt, lambda s: 1.0)

    def loss_r2():
        tr.model.train()
        with torch.no_grad():
            out = tr.step_mod(batch, torch.Generator().manual_seed(1))
        return float(out["loss_r2"]), float(out["loss"]) - float(out["loss_m"]) - 0.2 * float(out["loss_r"]) - 0.2 * float(out["loss_c"])

    before, extra = loss_r2()
    assert before > 0 and extra == pytest.approx(0.2 * before, rel=1e-4)  # loss = ... + beta * loss_r2
    for _ in range(3):
        tr.model.train()
        tr.opt.zero_grad()
        tr.step_mod(batch, torch.Generator().manual_seed(1))["loss"].backward()
        tr.opt.step()
    assert loss_r2()[0] < before


def test_coarse_only_source_trains_no_fine_stage(tmp_path):
    overrides = {"fine_passes": 2, "symmetric_fine": True}
    _, full = tiny_cfg(tmp_path, model={"overrides": overrides})
    _, coarse = tiny_cfg(tmp_path, model={"overrides": overrides}, coarse_only_sources=["homography"])
    torch.manual_seed(0)
    tr_full = Trainer(full, tmp_path / "full")
    torch.manual_seed(0)
    tr = Trainer(coarse, tmp_path / "coarse")
    assert tr.step_mod.coarse_only_sources == {"homography"}
    batch = build_data(coarse, log=lambda s: None)[0].batch(0, 0, 1, 2)
    with torch.no_grad():
        out_full = tr_full.step_mod(batch, torch.Generator().manual_seed(1))
    tr.model.zero_grad()
    out = tr.step_mod(batch, torch.Generator().manual_seed(1))
    assert out["loss_m"].item() == pytest.approx(out_full["loss_m"].item())
    assert float(out_full["loss_r"]) > 0 and float(out_full["loss_c"]) > 0
    assert all(out[k].item() == 0 for k in ("loss_r", "loss_c", "loss_r2"))
    assert out["loss"].item() == pytest.approx(out["loss_m"].item())
    out["loss"].backward()
    fine_grads = [p.grad for n, p in tr.model.named_parameters() if n.startswith("fine_head.")]
    assert all(g is None or not g.any() for g in fine_grads)


def test_epipolar_band_takes_unlabelled_entries_out_of_the_matching_loss(tmp_path):
    """A batch whose pairs carry a true-geometry band: entries leave the matching loss, the labels stay; band 0:
    the loss is the plain one to the bit."""
    _, cfg = tiny_cfg(tmp_path)
    torch.manual_seed(0)
    model, _ = build_model(cfg)
    mix, _ = build_data(cfg, log=lambda s: None)
    batch = mix.batch(0, 0, 1, 2)
    assert not batch["F01"].any() and not batch["epipolar_band"].any()  # homography pairs: no band
    step = TrainStep(model, fine_pad_min=8)
    model.eval()

    def run(b):
        torch.manual_seed(1)  # the fine stage's padding samples draw from the global generator too
        with torch.no_grad():
            return step(b, torch.Generator().manual_seed(1))

    plain = run(batch)
    F = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # rows: lines of a sideways move
    zero_band = {**batch, "F01": torch.stack([F, F]), "epipolar_band": torch.zeros(2)}
    assert torch.equal(run(zero_band)["loss_m"], plain["loss_m"]) and float(plain["n_unknown"]) == 0.0
    banded = run({**batch, "F01": torch.stack([F, F]), "epipolar_band": torch.full((2,), 8.0)})
    assert torch.isfinite(banded["loss_m"]) and float(banded["n_unknown"]) > 0
    assert torch.equal(banded["n_gt"], plain["n_gt"])


def test_unknown_coarse_only_source_is_a_clear_error(tmp_path):
    from matcher.errors import MatcherError

    with pytest.raises(MatcherError, match="coarse_only_sources names unknown sources.*realsmf"):
        tiny_cfg(tmp_path, coarse_only_sources=["realsmf"])


def test_resume_reproduces_next_step_exactly(tmp_path):
    _, cfg = tiny_cfg(tmp_path)
    torch.manual_seed(0)
    a = Trainer(cfg, tmp_path / "a")
    a.fit(max_steps=3)
    ck = torch.load(tmp_path / "a" / "last.pt", weights_only=True)
    assert ck["step"] == 3
    a.fit(max_steps=5)
    pa = {k: v.clone() for k, v in a.model.state_dict().items()}
    # a fresh process-equivalent: new trainer from the step-3 checkpoint
    (tmp_path / "b").mkdir()
    torch.save(ck, tmp_path / "b" / "last.pt")
    torch.manual_seed(123)  # a different global RNG state must not matter
    b = Trainer(cfg, tmp_path / "b", resume=True)
    assert b.step == 3
    b.fit(max_steps=5)
    for k, v in b.model.state_dict().items():
        assert torch.equal(v, pa[k]), k
    lines = [json.loads(x) for x in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines if r["type"] == "train"] == [1, 2, 3, 4, 5]


def test_ema_resumes_exactly_and_is_what_init_loads(tmp_path):
    from matcher.train.trainer import load_model_state

    _, cfg = tiny_cfg(tmp_path, ema_decay=0.9)
    torch.manual_seed(0)
    a = Trainer(cfg, tmp_path / "a")
    a.fit(max_steps=3)
    ck = torch.load(tmp_path / "a" / "last.pt", weights_only=True)
    assert ck["ema"]["updates"] == 3
    a.fit(max_steps=5)
    (tmp_path / "b").mkdir()
    torch.save(ck, tmp_path / "b" / "last.pt")
    b = Trainer(cfg, tmp_path / "b", resume=True)
    b.fit(max_steps=5)
    ea, eb = a.ema.module.state_dict(), b.ema.module.state_dict()
    assert all(torch.equal(ea[k], eb[k]) for k in ea)
    model = a.model.state_dict()
    assert any(not torch.equal(ea[k], model[k]) for k in ea if ea[k].is_floating_point())
    init = load_model_state(tmp_path / "a" / "last.pt")
    assert all(torch.equal(init[k], ea[k]) for k in ea)


def _ddp_worker(rank: int, world: int, port: int, cfg_path: str, out: str) -> None:
    import os

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world))
    torch.distributed.init_process_group("gloo", rank=rank, world_size=world)
    torch.set_num_threads(1)
    cfg = load_train_config(cfg_path)
    torch.manual_seed(0)
    model, _ = build_model(cfg)
    step = torch.nn.parallel.DistributedDataParallel(TrainStep(model, fine_pad_min=8), find_unused_parameters=True)
    mix, _ = build_data(cfg, log=lambda s: None)
    batch = mix.batch(0, rank, world, 1)
    out_ = step(batch, torch.Generator().manual_seed(rank))
    out_["loss"].backward()
    if rank == 0:
        torch.save({n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}, out)
    # both ranks leave together: rank 1 tearing gloo down while rank 0 still saves aborted a child once in CI
    torch.distributed.barrier()
    torch.distributed.destroy_process_group()


def test_ddp_gloo_two_processes_equals_one_process(tmp_path):
    import socket

    import torch.multiprocessing as mp

    cfg_path, cfg = tiny_cfg(tmp_path)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "ddp_grads.pt"
    mp.spawn(_ddp_worker, args=(2, port, str(cfg_path), str(out)), nprocs=2, join=True)
    ddp_grads = torch.load(out, weights_only=True)
    # one process: the same two shards (rank r = global slot r of step 0), gradients averaged
    torch.manual_seed(0)
    model, _ = build_model(cfg)
    mix, _ = build_data(cfg, log=lambda s: None)
    step = TrainStep(model, fine_pad_min=8)
    acc = {n: torch.zeros_like(p) for n, p in model.named_parameters()}
    for r in range(2):
        model.zero_grad()
        step(mix.batch(0, r, 2, 1), torch.Generator().manual_seed(r))["loss"].backward()
        for n, p in model.named_parameters():
            if p.grad is not None:
                acc[n] += p.grad / 2
    assert set(ddp_grads) <= set(acc)
    for n, g in ddp_grads.items():
        assert torch.allclose(g, acc[n], atol=1e-6, rtol=1e-4), n


def test_data_order_is_deterministic_and_rank_disjoint(tmp_path):
    _, cfg = tiny_cfg(tmp_path)
    mix, _ = build_data(cfg, log=lambda s: None)
    a = mix.batch(7, 0, 2, 2)
    b = mix.batch(7, 0, 2, 2)
    c = mix.batch(7, 1, 2, 2)
    assert torch.equal(a["image0"], b["image0"])
    assert not torch.equal(a["image0"], c["image0"])
    assert collate([mix.slot(7, 2, 4), mix.slot(7, 3, 4)])["image0"].equal(c["image0"])


def test_cli_train_smoke(tmp_path):
    from apps.cli import main

    cfg_path, _ = tiny_cfg(tmp_path, val_every=2)
    cfgd = yaml.safe_load(cfg_path.read_text())
    cfgd["data"]["val_fraction"] = 0.5
    cfg_path.write_text(yaml.safe_dump(cfgd))
    out = tmp_path / "run"
    assert main(["train", "--config", str(cfg_path), "--out", str(out), "--max-steps", "2"]) == 0
    assert (out / "last.pt").is_file() and (out / "best.pt").is_file()
    recs = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert any(r["type"] == "val" and "homography" in r for r in recs)
    assert main(["train", "--config", str(cfg_path), "--out", str(out), "--max-steps", "3", "--resume"]) == 0
    assert torch.load(out / "last.pt", weights_only=True)["step"] == 3
    assert main(["train", "--config", str(tmp_path / "missing.yaml")]) != 0


@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parents[1] / "configs").glob("train_*.yaml")),
                         ids=lambda p: p.stem)
def test_shipped_train_configs_load(path):
    # Every shipped recipe parses into a TrainConfig with no unknown keys, and its schedule is a known one.
    cfg = load_train_config(path)
    assert cfg.optim.total_steps > cfg.optim.warmup_steps >= 0
    assert cfg.optim.schedule in ("cosine", "step", "constant")


def test_every_config_init_is_shipped_or_written_by_an_earlier_recipe_step():
    # issue #19: a fresh checkout has no runs/; an init is a file in the tree, or the last.pt of the config that
    # the same recipe runs before it (its documented `--out runs/<name>`), so the v4 recipe is one sequence.
    import re

    root = Path(__file__).resolve().parents[1]
    outs = {}
    for p in sorted((root / "configs").glob("train_*.yaml")):
        m = re.search(rf"--config configs/{p.name}\s+--out (runs/\S+)", p.read_text())
        if m:
            outs[m.group(1)] = p.name
    for p in sorted((root / "configs").glob("train_*.yaml")):
        init = load_train_config(p).model.init
        if init is None:
            continue
        if init.startswith("runs/"):
            run = init.rsplit("/", 1)[0]
            assert run in outs and outs[run] != p.name, f"{p.name}: init {init} is written by no documented step"
        else:
            assert (root / init).is_file(), f"{p.name}: init {init} is not in the tree"
    chain = ["train_cpu.yaml", "train_cpu_real.yaml", "train_cpu_anneal.yaml", "train_cpu_ema.yaml"]
    inits = [load_train_config(root / "configs" / c).model.init for c in chain]
    assert inits[0] is None and [outs[i.rsplit("/", 1)[0]] for i in inits[1:]] == chain[:-1]


def test_auto_amp_on_cpu_follows_the_measured_bf16_speed(monkeypatch):
    import matcher.api as api
    from matcher.train.trainer import autocast_factory, resolve_amp

    cpu = torch.device("cpu")
    monkeypatch.setattr(api, "_BF16_FASTER", False)
    assert resolve_amp(cpu, "auto") == "none"
    with autocast_factory(cpu, "auto")():
        assert not torch.is_autocast_enabled("cpu")
    monkeypatch.setattr(api, "_BF16_FASTER", True)
    assert resolve_amp(cpu, "auto") == "bf16"
    with autocast_factory(cpu, "auto")():
        assert torch.is_autocast_enabled("cpu")
    assert resolve_amp(cpu, "none") == "none"  # an explicit setting is never second-guessed
    assert resolve_amp(torch.device("cuda"), "auto") == "bf16"
