"""Training configuration: dataclasses with defaults, merged with a YAML file (``configs/train_*.yaml``) and
``--set`` overrides by ``matcher.config_merge.merge_config``."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from matcher.config_merge import merge_config, read_yaml_mapping
from matcher.errors import MatcherError
from matcher.train.homography_data import HomographyConfig
from matcher.train.losses import LossConfig
from matcher.train.realmv_data import TeacherConfig
from matcher.train.rgbd_data import RGBDConfig, wide_rgbd_config


@dataclass
class ModelSection:
    preset: str = "deepmatcher-cpu"
    overrides: dict = field(default_factory=dict)  # MatcherConfig field overrides (e.g. tiny widths in tests)
    init: str | None = None  # checkpoint to initialise weights from (a fresh run only)
    # top-level DeepMatcher modules to keep fixed (no gradient, BatchNorm statistics frozen), e.g. [backbone, ftm,
    # coarse_stack] to train only the fine stage: a step then skips the backbone's backward, the bulk of its cost
    freeze: list = field(default_factory=list)


@dataclass
class DataSection:
    size: tuple[int, int] = (320, 240)  # W, H of the network input
    batch_size: int = 4  # pairs per process
    seed: int = 0
    photos_root: str | None = "../shared/data/photos"
    val_fraction: float = 0.05
    rgbd_roots: list = field(default_factory=list)  # ScanNet-layout scene dirs (or dirs of scenes) for training
    rgbd_val_roots: list = field(default_factory=list)  # held-out scenes for validation
    # a second RGB-D source, ``rgbd_wide`` in the mix, sampled at wide baselines (data.rgbd_wide: frame gap,
    # overlap, occlusion check); the same scene layout, often the same scenes as rgbd_roots
    rgbd_wide_roots: list = field(default_factory=list)
    rgbd_wide_val_roots: list = field(default_factory=list)
    scannet_index: str | None = None  # LoFTR pair-index file for a real ScanNet export
    scannet_root: str | None = None
    teacher_root: str | None = None  # apps/build_teacher_pairs.py output (directory with index.json): source realmv
    teacher_val_sets: list = field(default_factory=lambda: ["mv_bundler_et_kermit/kermit"])  # whole sets held out
    # SfM pairs (``apps/build_teacher_pairs.py --sfm`` output): source realsfm, labelled by ``data.sfm`` — their
    # correspondences are sparser but hold the pair's true geometry, so triangles may be larger (epipolar-checked)
    sfm_root: str | None = None
    sfm_val_sets: list = field(default_factory=lambda: ["mv_bundler_et_kermit/kermit"])
    mix: dict = field(default_factory=lambda: {"homography": 1.0, "rgbd": 1.0, "rgbd_wide": 1.0, "scannet": 1.0,
                                               "realmv": 1.0, "realsfm": 1.0})
    homography: HomographyConfig = field(default_factory=HomographyConfig)
    rgbd: RGBDConfig = field(default_factory=RGBDConfig)
    rgbd_wide: RGBDConfig = field(default_factory=wide_rgbd_config)
    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    sfm: TeacherConfig = field(default_factory=lambda: TeacherConfig(max_edge=48.0, epipolar_px=2.0))


@dataclass
class OptimSection:
    lr: float = 6e-4
    weight_decay: float = 0.1
    clip: float = 0.5
    schedule: str = "cosine"  # cosine | step (paper: halve every step_every steps) | constant
    warmup_steps: int = 100
    warmup_start: float = 0.1  # fraction of lr at step 0
    total_steps: int = 20000  # cosine horizon and default stop
    min_lr_ratio: float = 0.05
    step_every: int = 10000
    gamma: float = 0.5
    carry_warmup_steps: int = 20  # lr ramp after a run continues from a carry file (fresh AdamW moments)


@dataclass
class TrainSection:
    device: str = "auto"  # auto | cpu | cuda
    amp: str = "auto"  # auto (GPU: bf16; CPU: bf16 where measured faster, else fp32) | bf16 | fp16 | none
    threads: int = 2
    ckpt_every_min: float = 5.0
    val_every: int = 250
    val_pairs: int = 24  # per validation source
    log_every: int = 10
    fine_percent: float = 0.2
    fine_pad_min: int = 200
    psi: float = 8.0
    # sources whose pairs train only the coarse matching: their fine offsets and confidences are not supervised,
    # for labels good to a token but not to a pixel (the SfM pairs' warp is interpolated between sparse tracks)
    coarse_only_sources: list[str] = field(default_factory=list)
    plot: bool = True
    ema_decay: float = 0.0  # > 0: keep an EMA of the weights (matcher/train/ema.py); validated, kept and exported


@dataclass
class TrainConfig:
    model: ModelSection = field(default_factory=ModelSection)
    data: DataSection = field(default_factory=DataSection)
    optim: OptimSection = field(default_factory=OptimSection)
    train: TrainSection = field(default_factory=TrainSection)
    loss: LossConfig = field(default_factory=LossConfig)


def load_train_config(path: str | Path | None, overrides: dict | None = None) -> TrainConfig:
    """Defaults ← YAML file ← overrides (a nested dict, e.g. ``--set``), by ``matcher.config_merge``."""
    cfg = TrainConfig()
    if path is not None:
        data = read_yaml_mapping(path, hint="see configs/train_cpu.yaml", what="training config")
        cfg = merge_config(cfg, data, str(path))
    if overrides:
        cfg = merge_config(cfg, overrides, "overrides")
    known = set(DataSection().mix)
    unknown = sorted(set(cfg.train.coarse_only_sources) - known)
    if unknown:
        raise MatcherError(f"{path or 'overrides'}: train.coarse_only_sources names unknown sources {unknown}; "
                           f"use names of data.mix ({', '.join(sorted(known))})")
    return cfg


def parse_set(items: list[str]) -> dict:
    """``a.b.c=value`` strings (value parsed as YAML) → nested dict."""
    out: dict = {}
    for it in items:
        if "=" not in it:
            raise MatcherError(f"--set {it}: expected key.path=value")
        k, v = it.split("=", 1)
        node = out
        parts = k.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = yaml.safe_load(v)
    return out


def config_to_dict(cfg: TrainConfig) -> dict:
    return dataclasses.asdict(cfg)
