"""Helpers for file-based sources (image folder, ScanNet, TUM): reading image files, checking image headers
up front, nearest-timestamp association and the monotonic-timestamp rule.

Checking headers before the first frame (a few bytes per file) lets a bad folder fail at once, not after
minutes of processing: unreadable files and mixed image sizes are reported before any frame is produced.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence, TypeVar

import cv2
import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.frame_checks import check_image_pixels
from dm_vo.sources.base import FrameSource
from dm_vo.sources.config import FrameSelector, SourceConfig, natural_key
from dm_vo.sources.image_decode import jpeg_size, to_image_u8
from dm_vo.sources.intrinsics import CameraSpec
from dm_vo.types import Frame, Intrinsics

log = logging.getLogger("dm_vo.sources")

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def image_header_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from a PNG / JPEG / BMP header; None for formats it does not parse (TIFF).

    Raises DmVoError when the file is empty or its header is not an image header."""
    try:
        with open(path, "rb") as f:
            head = f.read(32)
            if not head:
                raise DmVoError(f"{path}: empty image file; remove or replace it")
            if head.startswith(b"\x89PNG\r\n\x1a\n") and len(head) >= 24 and head[12:16] == b"IHDR":
                w, h = struct.unpack(">II", head[16:24])
                if w and h:
                    return int(w), int(h)
            elif head.startswith(b"\xff\xd8"):
                size = jpeg_size(f)
                if size:
                    return size
            elif head.startswith(b"BM") and len(head) >= 26:
                w, h = struct.unpack("<ii", head[18:26])
                if w > 0 and h != 0:
                    return int(w), abs(int(h))
            elif head[:4] in (b"II*\x00", b"MM\x00*"):
                return None
    except OSError as e:
        raise DmVoError(f"{path}: cannot read ({e.strerror or e.__class__.__name__}); check permissions") from None
    raise DmVoError(f"{path}: not a readable image (bad or truncated header); remove or replace it")


def check_image_files(paths: Sequence[Path], on_bad: str, where: str) -> tuple[list[int], tuple[int, int] | None]:
    """Header check of every image: (indices of usable files, common size). Unreadable files raise (or are dropped
    when ``on_bad == "skip"``); different sizes always raise."""
    keep: list[int] = []
    size: tuple[int, int] | None = None
    first = None
    for i, p in enumerate(paths):
        try:
            s = image_header_size(p)
        except DmVoError as e:
            if on_bad == "error":
                raise DmVoError(f"{e}; or set on_bad_frame=skip to drop unreadable images") from None
            log.warning("%s; skipped", e)
            continue
        if s is not None:
            check_image_pixels(*s, str(p))  # before anything is decoded
            if size is None:
                size, first = s, p
            elif s != size:
                raise DmVoError(
                    f"{where}: mixed image sizes: {p.name} is {s[0]}x{s[1]} but {first.name} is {size[0]}x{size[1]}; "
                    "resize them to one size or split the sequence"
                )
        keep.append(i)
    return keep, size


def parse_time(token: str, where: str) -> float:
    """A timestamp in seconds; DmVoError for text and for nan / inf (they would break the time ordering)."""
    try:
        t = float(token)
    except ValueError:
        raise DmVoError(f"{where}: timestamp {token!r} is not a number") from None
    if not np.isfinite(t):
        raise DmVoError(f"{where}: timestamp {token!r} is not finite; fix the line")
    return t


def read_image(path: Path, what: str | None = None) -> np.ndarray:
    """Image file -> uint8 gray [H,W] or BGR [H,W,3] (alpha dropped, 16-bit scaled to 8)."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise DmVoError(f"{what or path}: cannot decode the image; remove or replace the file")
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return to_image_u8(img, "gray" if img.ndim == 2 else "bgr", str(what or path))


def read_depth_png(path: Path, scale: float) -> np.ndarray:
    """16-bit depth PNG -> float32 metres (raw * scale), 0 where invalid."""
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None:
        raise DmVoError(f"{path}: cannot decode the depth image; remove or replace the file")
    if d.ndim != 2 or d.dtype != np.uint16:
        raise DmVoError(f"{path}: depth must be a 16-bit single-channel PNG, got {d.dtype} with shape {d.shape}")
    return d.astype(np.float32) * np.float32(scale)


def associate(t_query: np.ndarray, t_ref: np.ndarray, tol: float) -> np.ndarray:
    """For each query time, the index of the nearest reference time within ``tol`` seconds, else -1."""
    t_query = np.asarray(t_query, dtype=float)
    t_ref = np.asarray(t_ref, dtype=float)
    out = np.full(t_query.shape, -1, dtype=int)
    if t_ref.size == 0 or t_query.size == 0:
        return out
    order = np.argsort(t_ref, kind="stable")
    ts = t_ref[order]
    j = np.searchsorted(ts, t_query)
    lo, hi = np.clip(j - 1, 0, len(ts) - 1), np.clip(j, 0, len(ts) - 1)
    best = np.where(np.abs(ts[hi] - t_query) < np.abs(ts[lo] - t_query), hi, lo)
    ok = np.abs(ts[best] - t_query) <= tol + 1e-9
    out[ok] = order[best[ok]]
    return out


def poses_at(t_query: np.ndarray, t_ref: np.ndarray, poses: np.ndarray, tol: float,
             interpolation: str = "nearest") -> list[np.ndarray | None]:
    """Ground-truth poses [N,4,4] (times ``t_ref``) read at each query time: the nearest within ``tol``
    seconds, or with ``interpolation="linear"`` interpolated between the two around it when both are within ``tol``
    (``dm_vo.geometry.transforms.interpolate_pose``); None where no pose is that close."""
    idx = associate(t_query, t_ref, tol)
    out = [poses[j].copy() if j >= 0 else None for j in idx]
    if interpolation != "linear" or len(t_ref) < 2:
        return out
    from dm_vo.geometry.transforms import interpolate_pose

    order = np.argsort(np.asarray(t_ref, dtype=float), kind="stable")
    t_ref, poses = np.asarray(t_ref, dtype=float)[order], np.asarray(poses)[order]
    hi = np.clip(np.searchsorted(t_ref, t_query), 1, len(t_ref) - 1)
    for k, (t, j) in enumerate(zip(np.asarray(t_query, dtype=float), hi)):
        t0, t1 = t_ref[j - 1], t_ref[j]
        if t0 <= t <= t1 and t1 > t0 and t - t0 <= tol + 1e-9 and t1 - t <= tol + 1e-9:
            out[k] = interpolate_pose(poses[j - 1], poses[j], (t - t0) / (t1 - t0))
    return out


def monotonic_keep(ts: np.ndarray, names: Sequence[str], policy: str, where: str) -> np.ndarray:
    """Boolean mask of frames whose timestamp is after every earlier kept one; raises under policy "error"."""
    keep = np.ones(len(ts), dtype=bool)
    last = -np.inf
    for i, t in enumerate(ts):
        if t <= last:
            msg = f"{where}: timestamp {t:.6f} of {names[i]} is not after the previous {last:.6f} (non-monotonic timestamps)"
            if policy == "error":
                raise DmVoError(msg + "; fix the timestamps or set on_nonmonotonic=skip")
            log.warning("%s; skipped", msg)
            keep[i] = False
        else:
            last = t
    return keep


@dataclass
class FileEntry:
    """One frame of a file-based sequence, before its image is read."""

    image: Path
    timestamp: float
    source_index: int
    depth: Path | None = None
    gt_pose: np.ndarray | None = None


class FileFrameSource(FrameSource):
    """Frames from a list of image files read one at a time (folder, ScanNet and TUM layouts build the list)."""

    depth_scale: float = 0.001  # raw depth units -> metres

    def __init__(self, root: Path, entries: list[FileEntry], camera: CameraSpec, cfg: SourceConfig,
                 depth_camera: CameraSpec | None = None, has_depth: bool = False, has_gt: bool = False):
        self.path = str(root)
        self.root = root
        self.cfg = cfg
        self.camera = camera
        self.depth_camera = depth_camera
        self.entries = entries
        self._has_depth, self._has_gt = has_depth, has_gt
        self.stats = {"frames": 0, "skipped_bad": 0, "with_depth": 0, "with_gt": 0}

    def length_hint(self) -> int | None:
        return len(self.entries)

    @property
    def has_depth(self) -> bool:
        return self._has_depth

    @property
    def has_ground_truth(self) -> bool:
        return self._has_gt

    def __iter__(self) -> Iterator[Frame]:
        self.stats = {"frames": 0, "skipped_bad": 0, "with_depth": 0, "with_gt": 0}
        size: tuple[int, int] | None = None
        K: Intrinsics | None = None
        for e in self.entries:
            try:
                image = read_image(e.image)
            except DmVoError as err:
                if self.cfg.on_bad_frame == "error":
                    raise DmVoError(f"{err}; or set on_bad_frame=skip to drop unreadable images") from None
                log.warning("%s; skipped", err)
                self.stats["skipped_bad"] += 1
                continue
            h, w = image.shape[:2]
            if size is None:
                size = (w, h)
                K = self.camera.for_image(w, h, f"{self.path} ({e.image.name})")
            elif size != (w, h):
                raise DmVoError(
                    f"{e.image}: image is {w}x{h} but earlier frames are {size[0]}x{size[1]}; mixed image sizes are "
                    "not supported, resize them to one size"
                )
            meta: dict = {"source_index": e.source_index}
            depth = None
            if e.depth is not None:
                depth = read_depth_png(e.depth, self.depth_scale)
                dh, dw = depth.shape
                if self.depth_camera is not None:
                    meta["depth_intrinsics"] = self.depth_camera.for_image(dw, dh, str(e.depth))
                else:
                    meta["depth_intrinsics"] = K if (dw, dh) == (w, h) else K.scaled(dw, dh)
            assert K is not None
            frame = Frame(self.stats["frames"], float(e.timestamp), image, K, depth, e.gt_pose, e.image.name, meta)
            self.stats["frames"] += 1
            self.stats["with_depth"] += depth is not None
            self.stats["with_gt"] += e.gt_pose is not None
            yield frame
        if self.stats["frames"] == 0:
            raise DmVoError(f"{self.path}: no readable frames; every image failed to decode")


_Entry = TypeVar("_Entry")


def select_entries(entries: list[_Entry], cfg: SourceConfig) -> list[_Entry]:
    """Apply start / step / max_frames to a sequence's entries (file entries, or any per-frame items)."""
    sel = FrameSelector(cfg)
    out = []
    for i, e in enumerate(entries):
        if sel.done:
            break
        if sel.keep(i):
            sel.accept()
            out.append(e)
    return out


def list_images(folder: Path) -> list[Path]:
    """Image files (by extension) directly in ``folder``, naturally sorted; hidden files ignored."""
    files = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and not p.name.startswith(".")
             and p.is_file()]
    return sorted(files, key=lambda p: natural_key(p.name))
