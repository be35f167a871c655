"""The training loop: data mix, AdamW + schedule, autocast, clipping, checkpoints with exact resume, logs, validation.

Data order is a pure function of (seed, global step, batch slot), and the FMM sub-sampling generator is seeded from
(seed, step, rank), so resuming from a checkpoint (model, optimiser, scheduler, scaler, RNG, step) reproduces the
run exactly. Under torchrun each rank takes its own slots of the global batch.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
from torch import nn

from matcher.errors import MatcherError
from matcher.train import ddp
from matcher.train.config import TrainConfig, config_to_dict
from matcher.train.ema import ModelEMA, training_weights
from matcher.train.export import TRAIN_FORMAT
from matcher.train.homography_data import HomographyPairs, PhotoCache, list_photos, split_photos
from matcher.train.realmv_data import (TeacherConfig, TeacherPairs, read_teacher_index, resolve_photos_root,
                                         split_by_set)
from matcher.train.rgbd_data import RGBDConfig, RGBDPairs, read_pair_index, scan_scenes
from matcher.train.step import TrainStep, collate
from matcher.train.validate import evaluate_batches


def build_model(cfg: TrainConfig) -> tuple[nn.Module, object]:
    """DeepMatcher from the preset named in the config (plus overrides); optionally initialised from a checkpoint."""
    from matcher.config import load_preset
    from matcher.model import DeepMatcher

    mcfg = load_preset(cfg.model.preset, cfg.model.overrides or None)
    model = DeepMatcher(mcfg)
    if cfg.model.init:
        sd = load_model_state(cfg.model.init)
        model.load_state_dict(sd)
    for name in frozen_modules(model, cfg.model.freeze):
        getattr(model, name).requires_grad_(False)
    return model, mcfg


def frozen_modules(model: nn.Module, names) -> list[str]:
    """Validated ``model.freeze`` names (top-level children of the DeepMatcher)."""
    children = dict(model.named_children())
    bad = [n for n in names or [] if n not in children]
    if bad:
        raise MatcherError(f"model.freeze: unknown module(s) {', '.join(map(str, bad))}; choose from {', '.join(children)}")
    return list(names or [])


def load_model_state(path: str | Path) -> dict:
    """Model state dict from a training checkpoint (its EMA weights when it has them) or a shipped checkpoint."""
    p = Path(path)
    if not p.is_file():
        raise MatcherError(f"{p}: checkpoint not found")
    ck = torch.load(p, map_location="cpu", weights_only=True)
    if isinstance(ck, dict) and ck.get("format") == TRAIN_FORMAT:
        return training_weights(ck)
    for k in ("state_dict", "model"):
        if isinstance(ck, dict) and isinstance(ck.get(k), dict):
            return {n: t.float() for n, t in ck[k].items()}
    raise MatcherError(f"{p}: not a DeepMatcher checkpoint (no state dict found)")


def lr_lambda(cfg: TrainConfig, rewarm_from: int | None = None):
    """Multiplier of the base lr at a step: linear warm-up from warmup_start, then cosine / step halving / constant.

    ``rewarm_from``: the step a run continued from a carry file (fresh AdamW moments); the multiplier ramps up again
    from ``warmup_start`` over ``optim.carry_warmup_steps`` steps after it."""
    o = cfg.optim

    def f(step: int) -> float:
        if rewarm_from is not None and rewarm_from <= step < rewarm_from + o.carry_warmup_steps:
            ramp = o.warmup_start + (1.0 - o.warmup_start) * (step - rewarm_from) / o.carry_warmup_steps
            return ramp * schedule(step)
        return schedule(step)

    def schedule(step: int) -> float:
        if step < o.warmup_steps:
            return o.warmup_start + (1.0 - o.warmup_start) * step / max(1, o.warmup_steps)
        s = step - o.warmup_steps
        if o.schedule == "cosine":
            t = min(1.0, s / max(1, o.total_steps - o.warmup_steps))
            return o.min_lr_ratio + (1 - o.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * t))
        if o.schedule == "step":
            return o.gamma ** (s // max(1, o.step_every))
        if o.schedule == "constant":
            return 1.0
        raise MatcherError(f"optim.schedule '{o.schedule}': expected cosine, step or constant")

    return f


def make_optimizer(model: nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    """AdamW; no weight decay on biases, norms and layer-scales (1-D parameters)."""
    decay, no_decay = [], []
    for _, p in model.named_parameters():
        if p.requires_grad:
            (decay if p.ndim >= 2 else no_decay).append(p)
    groups = [{"params": decay, "weight_decay": cfg.optim.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=cfg.optim.lr, betas=(0.9, 0.999))


def resolve_device(cfg: TrainConfig) -> torch.device:
    d = cfg.train.device
    if d == "auto":
        d = f"cuda:{ddp.local_rank()}" if torch.cuda.is_available() else "cpu"
    elif d == "cuda":
        d = f"cuda:{ddp.local_rank()}"
    return torch.device(d)


def resolve_amp(device: torch.device, amp: str) -> str:
    """``train.amp`` as run: "auto" is bf16 on a GPU, and on a CPU bf16 only where a bf16 matmul is measured faster
    than fp32 (``matcher.api.bf16_faster_on_cpu``): a CPU with AVX512-BF16 measured a training step 3.2x faster in
    bf16, an AVX2-only one 12x slower (docs/model_card.md)."""
    if amp != "auto":
        return amp
    if device.type == "cpu":
        from matcher.api import bf16_faster_on_cpu

        return "bf16" if bf16_faster_on_cpu() else "none"
    return "bf16"


def autocast_factory(device: torch.device, amp: str):
    """A zero-argument context factory for the configured mixed precision (``amp`` resolved by ``resolve_amp``)."""
    amp = resolve_amp(device, amp)
    if amp == "none":
        return contextlib.nullcontext
    dtype = {"bf16": torch.bfloat16, "fp16": torch.float16}.get(amp)
    if dtype is None:
        raise MatcherError(f"train.amp '{amp}': expected auto, bf16, fp16 or none")
    if dtype == torch.float16 and device.type == "cpu":
        raise MatcherError("train.amp fp16 is GPU-only; use bf16 on CPU")
    return lambda: torch.autocast(device_type=device.type, dtype=dtype)


def _resolve(p: str | None) -> str | None:
    """Paths in configs are relative to the working directory; ``$DMVO_DATA`` replaces ``../shared/data``."""
    if p is None:
        return None
    env = os.environ.get("DMVO_DATA")
    if env and p.startswith("../shared/data"):
        p = env + p[len("../shared/data"):]
    return os.path.expandvars(os.path.expanduser(p))


class DataMix:
    """Training sources with mixing weights; ``batch(step, rank, world, bs)`` is deterministic."""

    def __init__(self, sources: dict[str, object], weights: dict[str, float], seed: int) -> None:
        self.names = [n for n in sources if weights.get(n, 0) > 0]
        if not self.names:
            raise MatcherError("data: no training source configured (photos_root, rgbd_roots, scannet_index, "
                               "teacher_root or sfm_root)")
        w = np.array([float(weights[n]) for n in self.names])
        self.p = w / w.sum()
        self.sources = sources
        self.seed = seed

    def slot(self, step: int, slot: int, width: int) -> dict:
        rng = np.random.default_rng([self.seed, 3, step, slot])
        name = self.names[int(rng.choice(len(self.names), p=self.p))]
        return self.sources[name].sample(step * width + slot)

    def batch(self, step: int, rank: int, world: int, bs: int) -> dict:
        width = world * bs
        return collate([self.slot(step, rank * bs + k, width) for k in range(bs)])


def _add_rgbd_source(sources: dict, val_sources: dict, name: str, roots: list, val_roots: list, rcfg: RGBDConfig,
                     hw: tuple[int, int], seed: int, val_seed: int, log) -> None:
    """Rendered / exported RGB-D scenes as training source ``name`` (and its validation pairs, seed + ``val_seed``),
    sampled by ``rcfg`` (frame gap, covisibility)."""
    what = f"gap {rcfg.gap_range}, covisibility {rcfg.overlap_range}"
    if roots:
        recs = scan_scenes([_resolve(r) for r in roots], rcfg)
        sources[name] = RGBDPairs(recs, hw, seed, rcfg, True, name)
        log(f"{name}: {len(recs)} training pairs ({what})")
    if val_roots:
        vrecs = scan_scenes([_resolve(r) for r in val_roots], rcfg)
        if vrecs:
            val_sources[name] = RGBDPairs(vrecs, hw, seed + val_seed, rcfg, False, name)
        log(f"{name} val: {len(vrecs)} pairs")


def _add_teacher_source(sources: dict, val_sources: dict, name: str, root: str, val_sets: list[str],
                        tcfg: TeacherConfig, hw: tuple[int, int], photo_roots: list, seed: int, val_seed: int,
                        log) -> None:
    """Teacher / SfM pairs of ``root`` as training source ``name``; whole sets in ``val_sets`` validate instead."""
    recs, idx = read_teacher_index(root)
    photos = resolve_photos_root(idx, recs, photo_roots)
    train, val = split_by_set(recs, val_sets)
    sources[name] = TeacherPairs(train, photos, hw, seed, tcfg, True, name)
    if val:
        val_sources[name] = TeacherPairs(val, photos, hw, seed + val_seed, tcfg, False, name)
    log(f"{name}: {len(train)} pairs, {len(val)} held out ({', '.join(val_sets)})")


def build_data(cfg: TrainConfig, log=print) -> tuple[DataMix, dict[str, list[dict]]]:
    """Training mix and fixed validation batches per source."""
    d = cfg.data
    hw = (int(d.size[1]), int(d.size[0]))
    sources: dict[str, object] = {}
    val_sources: dict[str, object] = {}
    if d.photos_root:
        photos = list_photos(_resolve(d.photos_root))
        train_p, val_p = split_photos(photos, d.val_fraction)
        cache = PhotoCache(2 * max(hw))
        sources["homography"] = HomographyPairs(train_p, hw, d.seed, d.homography, True, cache)
        if val_p:
            val_sources["homography"] = HomographyPairs(val_p, hw, d.seed + 1000, d.homography, True, PhotoCache(2 * max(hw)))
        log(f"homography: {len(train_p)} train photos, {len(val_p)} held out")
    for name, roots, val_roots, rcfg, val_seed in (("rgbd", d.rgbd_roots, d.rgbd_val_roots, d.rgbd, 2000),
                                                    ("rgbd_wide", d.rgbd_wide_roots, d.rgbd_wide_val_roots,
                                                     d.rgbd_wide, 4000)):
        _add_rgbd_source(sources, val_sources, name, roots, val_roots, rcfg, hw, d.seed, val_seed, log)
    if d.scannet_index:
        srecs = read_pair_index(_resolve(d.scannet_index), _resolve(d.scannet_root) or ".")
        sources["scannet"] = RGBDPairs(srecs, hw, d.seed, d.rgbd, True, "scannet")
        log(f"scannet: {len(srecs)} indexed pairs")
    for name, root, val_sets, tcfg, val_seed in (("realmv", d.teacher_root, d.teacher_val_sets, d.teacher, 3000),
                                                  ("realsfm", d.sfm_root, d.sfm_val_sets, d.sfm, 5000)):
        if root:
            _add_teacher_source(sources, val_sources, name, _resolve(root), list(val_sets or []), tcfg, hw,
                                [_resolve(d.photos_root)], d.seed, val_seed, log)
    mix = DataMix(sources, d.mix, d.seed)
    val: dict[str, list[dict]] = {}
    bs = max(1, min(4, cfg.data.batch_size))
    for name, src in val_sources.items():
        samples = [src.sample(k) for k in range(cfg.train.val_pairs)]
        val[name] = [collate(samples[k : k + bs]) for k in range(0, len(samples), bs)]
    return mix, val


def _to(batch: dict, device: torch.device) -> dict:
    return {k: (v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


def save_atomic(obj: dict, path: Path) -> None:
    """torch.save to a temporary file beside ``path``, then rename (never a half-written checkpoint)."""
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


class Trainer:
    """Owns model, optimiser, schedule, data and logging for one run directory."""

    def __init__(self, cfg: TrainConfig, out: str | Path, resume: bool = False, log=None,
                 carry: str | Path | None = None) -> None:
        self.cfg = cfg
        self.out = Path(out)
        self.rank, self.world = ddp.rank(), ddp.world_size()
        self.is_main = self.rank == 0
        self._log = log or (lambda s: print(s, flush=True))
        if self.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
        torch.set_num_threads(max(1, cfg.train.threads))
        try:
            import cv2

            cv2.setNumThreads(1)
        except ImportError:  # pragma: no cover
            pass
        self.device = resolve_device(cfg)
        torch.manual_seed(cfg.data.seed)
        self.model, self.mcfg = build_model(cfg)
        self.model.to(self.device)
        self.frozen = list(cfg.model.freeze or [])  # validated and applied by build_model
        self.step_mod = TrainStep(self.model, cfg.loss, cfg.train.fine_percent, cfg.train.fine_pad_min, cfg.train.psi,
                                  refine_passes=self.mcfg.fine_passes - 1, symmetric_fine=self.mcfg.symmetric_fine,
                                  coarse_only_sources=set(cfg.train.coarse_only_sources))
        self.wrapped = ddp.wrap(self.step_mod, self.device) if self.world > 1 else self.step_mod
        self.opt = make_optimizer(self.model, cfg)
        self.rewarm_from: int | None = None  # the step a carry file was taken up at (see matcher.train.carry)
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, lr_lambda(cfg))
        self.amp = resolve_amp(self.device, cfg.train.amp)
        self.autocast = autocast_factory(self.device, self.amp)
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=(self.amp == "fp16"))
        self.ema = ModelEMA(self.model, cfg.train.ema_decay) if cfg.train.ema_decay > 0 else None
        self.step = 0
        self.best_score = -1.0
        self.best_step = -1
        self.mix: DataMix | None = None
        self.val: dict[str, list[dict]] = {}
        if resume and carry:
            raise MatcherError("--resume and --carry: pick one (--resume continues OUT/last.pt exactly, --carry a "
                               "carry file on a machine without it)")
        if resume:
            self.load(self.out / "last.pt")
        elif carry:
            if (self.out / "last.pt").is_file():
                self.log(f"note: {self.out / 'last.pt'} exists; --resume would continue it exactly, --carry "
                         "starts from the carry file and replaces it")
            self.take_up_carry(carry)

    def log(self, s: str) -> None:
        if self.is_main:
            self._log(s)

    # ---- checkpoints -------------------------------------------------------------------------------------------
    def state(self) -> dict:
        return {
            "format": TRAIN_FORMAT,
            "step": self.step,
            "model": self.model.state_dict(),
            "optimizer": self.opt.state_dict(),
            "scheduler": self.sched.state_dict(),
            "scaler": self.scaler.state_dict(),
            "rng_torch": torch.get_rng_state(),
            "ema": self.ema.state_dict() if self.ema else None,
            "best_score": self.best_score,
            "best_step": self.best_step,
            "rewarm_from": self.rewarm_from,
            "preset": self.cfg.model.preset,
            "preset_overrides": dict(self.cfg.model.overrides or {}),
            "train_config": json.loads(json.dumps(config_to_dict(self.cfg), default=str)),
        }

    def save(self, name: str = "last.pt") -> Path:
        p = self.out / name
        if self.is_main:
            save_atomic(self.state(), p)
        return p

    def load(self, path: Path) -> None:
        if not path.is_file():
            raise MatcherError(f"{path}: no checkpoint to resume from; run without --resume first")
        try:
            with warnings.catch_warnings():  # torch warns about the pickle protocol of foreign files
                warnings.simplefilter("ignore", UserWarning)
                ck = torch.load(path, map_location="cpu", weights_only=True)  # a pickle payload is refused, never run
        except Exception as e:  # corrupt zip, truncated file, disallowed pickle globals
            first = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
            if "weights only" in first.lower():
                first = "it holds pickled objects that safe loading refuses; they were not run"
            raise MatcherError(f"{path}: not a readable training checkpoint ({first}); resume from another run or "
                               "start without --resume") from None
        if not isinstance(ck, dict) or ck.get("format") != TRAIN_FORMAT:
            fmt = ck.get("format") if isinstance(ck, dict) else type(ck).__name__
            raise MatcherError(f"{path}: not a training checkpoint (format {fmt!r})")
        self.model.load_state_dict(ck["model"])
        self.opt.load_state_dict(ck["optimizer"])
        self.sched.load_state_dict(ck["scheduler"])
        self.rewarm_from = ck.get("rewarm_from")
        self._apply_schedule()
        self.scaler.load_state_dict(ck["scaler"]) if ck.get("scaler") else None
        torch.set_rng_state(ck["rng_torch"])
        if self.ema is not None:
            if ck.get("ema"):
                self.ema.load_state_dict(ck["ema"])
            else:  # EMA switched on for a resumed run: start it from the resumed weights
                self.ema = ModelEMA(self.model, self.cfg.train.ema_decay)
        self.step = int(ck["step"])
        self.best_score = float(ck.get("best_score", -1.0))
        self.best_step = int(ck.get("best_step", -1))
        self.log(f"resumed from {path} at step {self.step} (best score {self.best_score:.4f} @ {self.best_step})")

    def _apply_schedule(self) -> None:
        """Install the config's schedule (a changed one applies on resume) and set the lr of the current step."""
        self.sched.lr_lambdas = [lr_lambda(self.cfg, self.rewarm_from)] * len(self.opt.param_groups)
        for g, lam in zip(self.opt.param_groups, self.sched.lr_lambdas):
            g["lr"] = g["initial_lr"] * lam(self.sched.last_epoch)

    def take_up_carry(self, path: str | Path) -> None:
        """Continue a run from its carry file: weights, step and EMA count from it, fresh AdamW moments."""
        from matcher.train.carry import read_carry

        ck = read_carry(path)
        mine = (self.cfg.model.preset, dict(self.cfg.model.overrides or {}))
        theirs = (ck["preset"], dict(ck.get("preset_overrides") or {}))
        if mine != theirs:
            raise MatcherError(f"{path}: carry of preset {theirs[0]} {theirs[1] or ''} but the config trains "
                               f"{mine[0]} {mine[1] or ''}; pass the config the run was started with")
        weights = {k: (t.float() if t.is_floating_point() else t) for k, t in ck["weights"].items()}
        try:
            self.model.load_state_dict(weights)
        except RuntimeError as e:
            raise MatcherError(f"{path}: weights do not fit the model ({str(e).splitlines()[0]})") from None
        if self.ema is not None:
            self.ema = ModelEMA(self.model, self.cfg.train.ema_decay)
            self.ema.updates = int(ck.get("ema_updates", 0))
        self.step = int(ck["step"])
        self.best_score = float(ck.get("best_score", -1.0))
        self.best_step = int(ck.get("best_step", -1))
        self.rewarm_from = self.step
        self.sched.last_epoch = self.step
        self._apply_schedule()
        self.log(f"continued from carry {path} at step {self.step} (fresh AdamW moments, lr ramped up again over "
                 f"{self.cfg.optim.carry_warmup_steps} steps)")

    # ---- one step ----------------------------------------------------------------------------------------------
    def generator(self, step: int) -> torch.Generator:
        g = torch.Generator()
        g.manual_seed(int(self.cfg.data.seed) * 1_000_003 + step * 97 + self.rank)
        return g

    def train_step(self, batch: dict) -> dict:
        """Forward, backward, clip, optimiser and scheduler step; returns float metrics."""
        self.model.train()
        for name in self.frozen:
            getattr(self.model, name).eval()
        batch = _to(batch, self.device)
        self.opt.zero_grad(set_to_none=True)
        with self.autocast():
            losses = self.wrapped(batch, self.generator(self.step))
        self.scaler.scale(losses["loss"]).backward()
        self.scaler.unscale_(self.opt)
        gn = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.optim.clip)
        self.scaler.step(self.opt)
        self.scaler.update()
        self.sched.step()
        if self.ema is not None:
            self.ema.update(self.model)
        self.step += 1
        out = {k: float(v.detach()) for k, v in losses.items()}
        out["grad_norm"] = float(gn)
        out["lr"] = self.opt.param_groups[0]["lr"]
        return out

    # ---- validation --------------------------------------------------------------------------------------------
    def validate(self) -> dict:
        res: dict = {"type": "val", "step": self.step}
        scores = []
        net = self.ema.module if self.ema is not None else self.model
        for name, batches in self.val.items():
            m = evaluate_batches(net, [_to(b, self.device) for b in batches], self.autocast)
            res[name] = m
            scores.append(m["score"])
        res["score"] = float(np.mean(scores)) if scores else 0.0
        return res

    # ---- loop --------------------------------------------------------------------------------------------------
    def fit(self, max_steps: int | None = None, time_budget_min: float | None = None) -> dict:
        cfg = self.cfg
        if self.mix is None:
            self.mix, self.val = build_data(cfg, self.log)
        stop_at = max_steps if max_steps is not None else cfg.optim.total_steps
        t_start = time.time()
        deadline = t_start + 60 * time_budget_min if time_budget_min else None
        last_ckpt = time.time()
        stop = {"flag": False}

        def _sig(*_):
            stop["flag"] = True

        old = None
        if threading_main():
            old = signal.signal(signal.SIGTERM, _sig)
        metrics_f = open(self.out / "metrics.jsonl", "a") if self.is_main else None
        bs = cfg.data.batch_size
        pool = ThreadPoolExecutor(1)
        fut = pool.submit(self.mix.batch, self.step, self.rank, self.world, bs)
        acc: dict[str, float] = {}
        n_acc = 0
        t_int = time.time()
        bar = _progress(self.is_main, self.step, stop_at)
        last_val: dict = {}
        try:
            while self.step < stop_at and not stop["flag"]:
                if deadline and time.time() > deadline:
                    self.log("time budget reached")
                    break
                batch = fut.result()
                if self.step + 1 < stop_at:
                    fut = pool.submit(self.mix.batch, self.step + 1, self.rank, self.world, bs)
                m = self.train_step(batch)
                for k, v in m.items():
                    acc[k] = acc.get(k, 0.0) + v
                n_acc += 1
                bar.update(1)
                if self.step % cfg.train.log_every == 0 and self.is_main:
                    rec = {"type": "train", "step": self.step, **{k: v / n_acc for k, v in acc.items()}}
                    rec["sec_per_step"] = (time.time() - t_int) / n_acc
                    rec["time"] = time.time()
                    metrics_f.write(json.dumps(rec) + "\n")
                    metrics_f.flush()
                    bar.set_postfix(loss=f"{rec['loss']:.3f}", s_it=f"{rec['sec_per_step']:.2f}")
                    acc, n_acc, t_int = {}, 0, time.time()
                if self.val and self.step % cfg.train.val_every == 0:
                    last_val = self._validate_and_keep(metrics_f)
                if time.time() - last_ckpt > 60 * cfg.train.ckpt_every_min:
                    self.save()
                    last_ckpt = time.time()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
            bar.close()
            self.save()
            if self.is_main and metrics_f:
                metrics_f.close()
                if cfg.train.plot:
                    plot_metrics(self.out / "metrics.jsonl", self.out / "loss.png")
            if old is not None:
                signal.signal(signal.SIGTERM, old)
        self.log(f"stopped at step {self.step}; checkpoint {self.out / 'last.pt'}")
        return last_val

    def _validate_and_keep(self, metrics_f) -> dict:
        res = self.validate()
        if self.is_main:
            metrics_f.write(json.dumps(res) + "\n")
            metrics_f.flush()
            parts = [f"{n}: {res[n]['coarse_within1']:.3f} within1, {res[n]['final_matches']:.0f} matches, "
                     f"fine med {res[n]['fine_err_median']:.2f}px, prec3 {res[n]['fine_prec3px']:.3f}"
                     for n in self.val]
            self.log(f"[val step {self.step}] score {res['score']:.4f} | " + " | ".join(parts))
            if res["score"] > self.best_score:
                self.best_score, self.best_step = res["score"], self.step
                self.save("best.pt")
            if self.cfg.train.plot:
                plot_metrics(self.out / "metrics.jsonl", self.out / "loss.png")
        return res


def threading_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _progress(enabled: bool, start: int, total: int):
    from tqdm import tqdm

    tty = sys.stderr.isatty()
    return tqdm(total=total, initial=start, disable=not enabled, mininterval=1.0 if tty else 60.0, desc="train",
                dynamic_ncols=True)


def plot_metrics(jsonl: Path, png: Path) -> None:
    """Loss terms (train, smoothed) and validation metrics vs step, written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr, va = [], []
    for line in jsonl.read_text().splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue
        (tr if r.get("type") == "train" else va).append(r)
    if not tr:
        return
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    steps = [r["step"] for r in tr]
    for k in ("loss", "loss_m", "loss_r", "loss_c"):
        ax[0].plot(steps, [r[k] for r in tr], label=k, lw=1)
    ax[0].set_yscale("log")
    ax[0].set_xlabel("step")
    ax[0].set_title("training loss")
    ax[0].legend()
    for src in sorted({k for r in va for k, v in r.items() if isinstance(v, dict)}):
        vs = [r for r in va if src in r]
        st = [r["step"] for r in vs]
        ax[1].plot(st, [r[src]["coarse_within1"] for r in vs], label=f"{src} coarse within 1 cell")
        ax[1].plot(st, [r[src]["fine_prec3px"] for r in vs], label=f"{src} fine < 3 px")
        ax[1].plot(st, [r[src]["fine_prec1px"] for r in vs], "--", label=f"{src} fine < 1 px")
    ax[1].set_ylim(0, 1)
    ax[1].set_xlabel("step")
    ax[1].set_title("validation")
    if va:
        ax[1].legend(fontsize=8)
    fig.tight_layout()
    tmp = png.with_name(f".{png.stem}.tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, png)
