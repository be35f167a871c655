"""RGB-D pairs in the ScanNet export layout, sampled by covisibility (as LoFTR samples ScanNet at 0.4–0.8 overlap).

Scene layout (``SensReader`` export; the synthetic generator writes the same)::

    scene/color/<id>.jpg  scene/depth/<id>.png (uint16 mm)  scene/pose/<id>.txt (4x4 camera-to-world)
    scene/intrinsic/intrinsic_color.txt (4x4 or 3x3)

Depth is resized (nearest) to the network input and assumed registered to the colour image, as LoFTR does for
ScanNet. A LoFTR/SuperGlue pair-index file (``name0 name1 rot0 rot1 K0(9) K1(9) T_0to1(16)``) is also accepted, so
the paper's ScanNet recipe runs on a user's own export.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from matcher.errors import MatcherError
from matcher.train.augment import PhotometricConfig, photometric
from matcher.train.homography_data import warp_sample
from matcher.train.supervision import token_centers_np, warp_depth


@dataclass
class RGBDConfig:
    """Pair selection and loading options."""

    overlap_range: tuple[float, float] = (0.4, 0.8)
    # frame-index gap (after frame_step) a pair must also lie in, e.g. (10, 60) for wide baselines; None: any gap
    gap_range: tuple[int, int] | None = None
    frame_step: int = 1  # use every n-th frame of a scene when building pairs
    max_frames: int = 400  # per scene, after frame_step
    grid: tuple[int, int] = (30, 40)  # points per frame for the covisibility estimate
    depth_scale: float = 1000.0  # depth PNG units per metre
    depth_check: float | None = None  # relative depth tolerance for labels (off, spec §4)
    photometric: PhotometricConfig = field(default_factory=lambda: PhotometricConfig(strength=0.5))


def wide_rgbd_config() -> RGBDConfig:
    """Wide-baseline pair selection (issue #20): frame gaps 10–60, overlap down to 0.1, and the occlusion check on
    (a label only where the destination depth agrees within 5 %), since wide gaps see around depth edges."""
    return RGBDConfig(overlap_range=(0.1, 0.8), gap_range=(10, 60), depth_check=0.05)


def _read_matrix(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    try:
        m = np.loadtxt(path, dtype=np.float64)
    except (OSError, ValueError) as e:
        raise MatcherError(f"{path}: cannot read matrix ({e}); expected whitespace-separated numbers") from e
    if shape is not None and m.shape != shape:
        raise MatcherError(f"{path}: expected a {shape[0]}x{shape[1]} matrix, got shape {m.shape}")
    return m


def read_intrinsics(path: Path) -> np.ndarray:
    """3x3 K from a 3x3 or 4x4 intrinsic file."""
    m = _read_matrix(path)
    if m.shape not in ((3, 3), (4, 4)):
        raise MatcherError(f"{path}: intrinsics must be 3x3 or 4x4, got {m.shape}")
    return m[:3, :3].copy()


def scale_intrinsics(K: np.ndarray, src_hw: tuple[int, int], dst_hw: tuple[int, int]) -> np.ndarray:
    """K for an image resized from src to dst (p_new = (p+0.5)/s − 0.5, s = src/dst per axis)."""
    sx, sy = src_hw[1] / dst_hw[1], src_hw[0] / dst_hw[0]
    K2 = K.copy()
    K2[0, 0] /= sx
    K2[1, 1] /= sy
    K2[0, 1] /= sx
    K2[0, 2] = (K[0, 2] + 0.5) / sx - 0.5
    K2[1, 2] = (K[1, 2] + 0.5) / sy - 0.5
    return K2


class Scene:
    """One ScanNet-layout scene: frame ids with a finite pose, colour/depth paths, colour intrinsics."""

    def __init__(self, root: Path, cfg: RGBDConfig) -> None:
        self.root = Path(root)
        for sub in ("color", "depth", "pose"):
            if not (self.root / sub).is_dir():
                raise MatcherError(f"{self.root}: missing {sub}/; expected a ScanNet export (color/ depth/ pose/ intrinsic/)")
        self.K = read_intrinsics(self.root / "intrinsic" / "intrinsic_color.txt")
        ids = sorted((p.stem for p in (self.root / "color").glob("*.jpg")), key=_frame_key)
        ids = [i for i in ids if (self.root / "depth" / f"{i}.png").is_file() and (self.root / "pose" / f"{i}.txt").is_file()]
        ids = ids[:: max(1, cfg.frame_step)][: cfg.max_frames]
        self.poses: dict[str, np.ndarray] = {}
        for i in ids:
            T = _read_matrix(self.root / "pose" / f"{i}.txt", (4, 4))
            if np.all(np.isfinite(T)):
                self.poses[i] = T
        self.ids = [i for i in ids if i in self.poses]
        self.cfg = cfg

    def color_path(self, i: str) -> Path:
        return self.root / "color" / f"{i}.jpg"

    def depth_path(self, i: str) -> Path:
        return self.root / "depth" / f"{i}.png"

    def covisible_pairs(self) -> list[tuple[str, str, float]]:
        """Frame pairs whose symmetric overlap (min of both directions) lies in ``cfg.overlap_range``."""
        if len(self.ids) < 2:
            return []
        gh, gw = self.cfg.grid
        depths = []
        shape = None
        for i in self.ids:
            d = read_depth(self.depth_path(i), self.cfg.depth_scale)
            shape = shape or d.shape
            depths.append(cv2.resize(d, (gw, gh), interpolation=cv2.INTER_NEAREST))
        H0, W0 = shape
        K = scale_intrinsics(self.K, _color_hw(self.color_path(self.ids[0])), (gh, gw))
        ys, xs = np.mgrid[0:gh, 0:gw]
        pix = np.stack([xs.ravel(), ys.ravel(), np.ones(gh * gw)], 1)
        rays = pix @ np.linalg.inv(K).T
        D = np.stack([d.ravel() for d in depths])  # [F,P]
        Tw = np.stack([self.poses[i] for i in self.ids])  # c2w [F,4,4]
        Tinv = np.linalg.inv(Tw)
        F_ = len(self.ids)
        ov = np.zeros((F_, F_))
        for a in range(F_):
            ok = D[a] > 0
            if ok.sum() == 0:
                continue
            Xc = rays[ok] * D[a][ok, None]
            Xw = Xc @ Tw[a, :3, :3].T + Tw[a, :3, 3]
            Xb = np.einsum("fij,pj->fpi", Tinv[:, :3, :3], Xw) + Tinv[:, None, :3, 3]  # [F,P,3]
            z = Xb[..., 2]
            proj = Xb @ K.T
            u = proj[..., 0] / np.maximum(z, 1e-6)
            v = proj[..., 1] / np.maximum(z, 1e-6)
            inside = (z > 1e-6) & (u >= -0.5) & (v >= -0.5) & (u < gw - 0.5) & (v < gh - 0.5)
            ui = np.clip(np.floor(u + 0.5).astype(int), 0, gw - 1)
            vi = np.clip(np.floor(v + 0.5).astype(int), 0, gh - 1)
            db = D[np.arange(F_)[:, None], vi * gw + ui]
            vis = inside & (db > 0) & (np.abs(db - z) < 0.1 * np.maximum(z, 1e-6))
            ov[a] = vis.mean(1)
        sym = np.minimum(ov, ov.T)
        lo, hi = self.cfg.overlap_range
        g_lo, g_hi = self.cfg.gap_range if self.cfg.gap_range is not None else (1, F_)
        out = []
        for a in range(F_):
            for b in range(a + max(1, int(g_lo)), min(F_, a + int(g_hi) + 1)):
                if lo <= sym[a, b] <= hi:
                    out.append((self.ids[a], self.ids[b], float(sym[a, b])))
        return out


def _frame_key(s: str):
    digits = "".join(ch for ch in s if ch.isdigit())
    return (int(digits) if digits else 0, s)


def _color_hw(path: Path) -> tuple[int, int]:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise MatcherError(f"{path}: cannot decode colour image")
    return img.shape[:2]


def read_depth(path: Path, scale: float) -> np.ndarray:
    """Depth PNG → float32 metres (0 = invalid)."""
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None or d.ndim != 2:
        raise MatcherError(f"{path}: cannot read depth PNG (expected single-channel uint16 millimetres)")
    return d.astype(np.float32) / scale


@dataclass
class PairRecord:
    """Everything needed to load one RGB-D pair (paths, colour K at full size, T_0to1)."""

    color0: Path
    color1: Path
    depth0: Path
    depth1: Path
    K0: np.ndarray
    K1: np.ndarray
    T_0to1: np.ndarray


def scan_scenes(roots: list[str | Path], cfg: RGBDConfig) -> list[PairRecord]:
    """All covisible pairs of every scene directory under each root (a root may itself be one scene)."""
    recs: list[PairRecord] = []
    for root in roots:
        root = Path(root)
        if not root.is_dir():
            raise MatcherError(f"{root}: RGB-D root not found; point data.rgbd_roots at ScanNet-layout scenes")
        scene_dirs = [root] if (root / "color").is_dir() else sorted(p for p in root.iterdir() if (p / "color").is_dir())
        for sd in scene_dirs:
            sc = Scene(sd, cfg)
            for a, b, _ in sc.covisible_pairs():
                Ta, Tb = sc.poses[a], sc.poses[b]
                recs.append(
                    PairRecord(sc.color_path(a), sc.color_path(b), sc.depth_path(a), sc.depth_path(b), sc.K, sc.K, np.linalg.inv(Tb) @ Ta)
                )
    return recs


def _depth_for(color_name: str) -> str:
    if ".color." in color_name:
        return color_name.replace(".color.jpg", ".depth.png").replace(".color.png", ".depth.png")
    return str(Path(color_name.replace("/color/", "/depth/")).with_suffix(".png"))


def read_pair_index(path: str | Path, root: str | Path) -> list[PairRecord]:
    """Pairs from a LoFTR/SuperGlue index file; image names are relative to ``root``."""
    path, root = Path(path), Path(root)
    recs = []
    for ln, line in enumerate(Path(path).read_text().splitlines(), 1):
        tok = line.split()
        if not tok:
            continue
        if len(tok) != 38:
            raise MatcherError(f"{path}:{ln}: expected 38 fields (name0 name1 rot0 rot1 K0 K1 T_0to1), got {len(tok)}")
        vals = np.array(tok[4:], dtype=np.float64)
        recs.append(
            PairRecord(
                root / tok[0], root / tok[1], root / _depth_for(tok[0]), root / _depth_for(tok[1]),
                vals[:9].reshape(3, 3), vals[9:18].reshape(3, 3), vals[18:].reshape(4, 4),
            )
        )
    return recs


def load_gray(path: Path, hw: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int]]:
    """Grayscale image resized to ``hw`` and its original (H, W)."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise MatcherError(f"{path}: cannot decode image")
    src = img.shape[:2]
    if src != tuple(hw):
        interp = cv2.INTER_AREA if src[0] > hw[0] else cv2.INTER_LINEAR
        img = cv2.resize(img, (hw[1], hw[0]), interpolation=interp)
    return img, src


def rgbd_sample(rec: PairRecord, hw: tuple[int, int], cfg: RGBDConfig, rng: np.random.Generator | None, source: str) -> dict:
    """Load, resize, augment and supervise one RGB-D pair."""
    img0, src0 = load_gray(rec.color0, hw)
    img1, src1 = load_gray(rec.color1, hw)
    d0 = cv2.resize(read_depth(rec.depth0, cfg.depth_scale), (hw[1], hw[0]), interpolation=cv2.INTER_NEAREST)
    d1 = cv2.resize(read_depth(rec.depth1, cfg.depth_scale), (hw[1], hw[0]), interpolation=cv2.INTER_NEAREST)
    K0 = scale_intrinsics(rec.K0, src0, hw)
    K1 = scale_intrinsics(rec.K1, src1, hw)
    T = rec.T_0to1
    if rng is not None:
        img0 = photometric(img0, rng, cfg.photometric)
        img1 = photometric(img1, rng, cfg.photometric)
    hwc = (hw[0] // 8, hw[1] // 8)
    c = token_centers_np(hwc)
    w01, v01 = warp_depth(c, d0, K0, K1, T, hw, d1, cfg.depth_check)
    w10, v10 = warp_depth(c, d1, K1, K0, np.linalg.inv(T), hw, d0, cfg.depth_check)
    return {
        **warp_sample(img0, img1, w01, v01, w10, v10, source),
        "K0": torch.from_numpy(K0).float(),
        "K1": torch.from_numpy(K1).float(),
        "T_0to1": torch.from_numpy(T).float(),
    }


class RGBDPairs:
    """Indexable source of RGB-D training pairs; ``sample(index)`` is deterministic in (seed, index)."""

    def __init__(self, records: list[PairRecord], hw: tuple[int, int], seed: int = 0, cfg: RGBDConfig | None = None,
                 augment: bool = True, name: str = "rgbd") -> None:
        if not records:
            raise MatcherError(f"{name}: no covisible RGB-D pairs found; check data.rgbd_roots and overlap_range")
        self.records = records
        self.hw = hw
        self.seed = seed
        self.cfg = cfg or RGBDConfig()
        self.augment = augment
        self.name = name

    def __len__(self) -> int:
        return len(self.records)

    def sample(self, index: int) -> dict:
        rng = np.random.default_rng([self.seed, 11, index])
        rec = self.records[int(rng.integers(len(self.records)))]
        if rng.random() < 0.5:
            rec = PairRecord(rec.color1, rec.color0, rec.depth1, rec.depth0, rec.K1, rec.K0, np.linalg.inv(rec.T_0to1))
        return rgbd_sample(rec, self.hw, self.cfg, rng if self.augment else None, self.name)
