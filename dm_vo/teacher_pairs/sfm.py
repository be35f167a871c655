"""SfM reconstruction → teacher-format pairs: real multi-view pairs whose correspondences are triangulated tracks.

COLMAP (``pycolmap``: SIFT, exhaustive matching, incremental mapping; CPU) reconstructs each photo set, or an
existing COLMAP model is read. Every two registered images that share at least ``min_shared`` 3-D points give one
pair: the two observations of each shared point are a correspondence, kept only when both reproject within
``max_reproj_px`` under the model, so each one agrees with the bundle-adjusted poses and points of the whole set, not
just one fundamental matrix. This reaches baselines (20–60° of rotation) no video teacher covers.

The output is the format ``matcher.train.realmv_data`` reads (``<out>/index.json`` + ``<out>/pairs/NNNNN.npz``),
so ``TeacherPairs`` trains on it unchanged. Conventions, as the XFeat teacher's (``dm_vo.teacher_pairs.build``):
images are stored at long side ≤ ``max_side`` (the size ``candidates.load_resized`` gives), points are in those
stored pixels with integer coordinates at pixel centres (COLMAP puts the top-left pixel's centre at (0.5, 0.5):
``x_stored = x_colmap · s − 0.5``), set names are the image folders relative to the photos root (so
``data.teacher_val_sets`` holds out the same scenes). Per pair the npz also carries the relative pose
(``R``, ``t``: cam1_from_cam0, SfM units), the pinhole ``K0``/``K1`` in stored pixels, the lens distortion
(``camera_model0``, ``dist0``…), ``F`` (from K, R, t; pinhole, so it ignores the distortion), the 3-D point ids and
each point's reprojection error; the index record carries the baselines (relative rotation in degrees, translation
over median depth, median triangulation angle) and the median Sampson error under the SfM pose (undistorted).

``pycolmap`` is optional (``pip install 'dm-vo[sfm]'``) and imported only to reconstruct or read a model; the
track → pair conversion (``pair_records``) is plain numpy over ``SfmModel``.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from dm_vo.errors import DmVoError

SOURCE_SFM = 3  # ``source`` code of a track correspondence (the XFeat teacher uses 0 LighterGlue, 1 MNN, 2 SIFT)
ROTATION_BUCKETS = ((0, 10), (10, 20), (20, 30), (30, 45), (45, None))  # degrees, for the per-set report
MARKER_COMMAND = "build_teacher_pairs --sfm"  # output_guard marker: never silently replaces an XFeat teacher build
NOT_SETS = ("mv_demo_pairs",)  # pairs of unrelated scenes grouped by file name, not a multi-view set

# COLMAP camera models with their parameter order (pinhole part first, then distortion)
_MODELS = {"SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 4, "RADIAL": 5, "OPENCV": 8}


@dataclass
class SfmConfig:
    """Reconstruction settings (COLMAP) and the pair rules; pixel thresholds are in stored (resized) pixels."""

    max_image_size: int = 1000  # SIFT extraction: long side (COLMAP rescales keypoints to full resolution)
    max_features: int = 8192
    # DSP-SIFT and guided matching: +60 % tracks on kermit, +33 % on fern for ~3.5x the time (1 thread, shared EPYC)
    domain_size_pooling: bool = True
    guided_matching: bool = True
    camera_model: str = "SIMPLE_RADIAL"
    threads: int = 1
    seed: int = 0
    mapper_seconds: float = 480.0  # incremental mapping gives up after this (COLMAP max_runtime_seconds)
    max_side: int = 640  # stored pair size, as the XFeat teacher's
    min_shared: int = 50  # 3-D points two images must share (after the reprojection filter) to make a pair
    max_reproj_px: float = 1.5  # an observation is kept when it reprojects within this (stored pixels)
    # a model of two images is two-view matching only, nothing confirms it (Lund: a bogus 108° pair); three or more
    min_model_images: int = 3


@dataclass
class SfmCamera:
    """A COLMAP camera: model name, full-resolution size (W, H) and parameters in COLMAP's order."""

    model: str
    width: int
    height: int
    params: np.ndarray

    def __post_init__(self) -> None:
        if self.model not in _MODELS:
            raise DmVoError(f"camera model {self.model}: not supported for SfM pairs (use one of "
                            f"{', '.join(_MODELS)}; reconstruct with --sfm-camera-model SIMPLE_RADIAL)")
        self.params = np.asarray(self.params, np.float64)
        if len(self.params) != _MODELS[self.model]:
            raise DmVoError(f"camera model {self.model}: {len(self.params)} parameters, expected {_MODELS[self.model]}")

    def pinhole(self) -> tuple[float, float, float, float]:
        """fx, fy, cx, cy (COLMAP pixel convention)."""
        p = self.params
        if self.model == "PINHOLE" or self.model == "OPENCV":
            return p[0], p[1], p[2], p[3]
        return p[0], p[0], p[1], p[2]

    def distortion(self) -> np.ndarray:
        p = self.params
        return {"SIMPLE_PINHOLE": p[3:], "PINHOLE": p[4:], "SIMPLE_RADIAL": p[3:], "RADIAL": p[3:],
                "OPENCV": p[4:]}[self.model]

    def _distort(self, xy: np.ndarray) -> np.ndarray:
        """Normalised undistorted → normalised distorted coordinates."""
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        d = self.distortion()
        if self.model in ("SIMPLE_PINHOLE", "PINHOLE"):
            return xy.copy()
        if self.model == "SIMPLE_RADIAL":
            return xy * (1 + d[0] * r2)[:, None]
        if self.model == "RADIAL":
            return xy * (1 + d[0] * r2 + d[1] * r2 * r2)[:, None]
        k1, k2, p1, p2 = d
        radial = 1 + k1 * r2 + k2 * r2 * r2
        return np.stack([x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                         y * radial + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)], 1)

    def project(self, Xc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (COLMAP convention) of camera-frame points ``[N,3]``, and whether each lies in front."""
        z = Xc[:, 2]
        front = z > 1e-9
        xy = Xc[:, :2] / np.where(front, z, 1.0)[:, None]
        fx, fy, cx, cy = self.pinhole()
        xd = self._distort(xy)
        return np.stack([fx * xd[:, 0] + cx, fy * xd[:, 1] + cy], 1), front

    def normalized(self, uv: np.ndarray, iters: int = 100) -> np.ndarray:
        """Undistorted normalised coordinates of pixels ``uv`` (fixed-point inversion of the distortion); NaN where
        the inversion does not converge (a distortion that folds the image there)."""
        fx, fy, cx, cy = self.pinhole()
        xd = np.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy], 1)
        if self.model in ("SIMPLE_PINHOLE", "PINHOLE"):
            return xd
        x = xd.copy()
        with np.errstate(over="ignore", invalid="ignore"):
            for _ in range(iters):
                x = x + (xd - self._distort(x))
            ok = np.isfinite(x).all(1) & (np.abs(self._distort(x) - xd).max(1) < 1e-9)
        x[~ok] = np.nan
        return x

    def bogus(self) -> bool:
        """COLMAP's own test of implausible intrinsics (focal 0.1–10× the longest side, distortion terms ≤ 1)."""
        fx, fy, _, _ = self.pinhole()
        side = max(self.width, self.height)
        return not (0.1 <= fx / side <= 10 and 0.1 <= fy / side <= 10) or bool(np.any(np.abs(self.distortion()) > 1))


@dataclass
class SfmImage:
    """A registered image: path relative to the photos root, camera id, pose cam_from_world (R, t) and its
    keypoints (COLMAP pixels) with the 3-D point each observes (−1: none)."""

    name: str
    camera: int
    R: np.ndarray
    t: np.ndarray
    xy: np.ndarray
    point_ids: np.ndarray


@dataclass
class SfmModel:
    """One reconstruction of one set: cameras, registered images, 3-D points (ids and positions)."""

    set: str
    cameras: dict[int, SfmCamera]
    images: list[SfmImage]
    point_ids: np.ndarray
    xyz: np.ndarray
    model: int = 0  # sub-model index (COLMAP may split a set into several)
    images_total: int = 0  # images of the set given to the SfM, registered or not
    skipped: list[str] = field(default_factory=list)  # registered images left out (see model_from_pycolmap)


def stored_scale(width: int, height: int, max_side: int) -> tuple[tuple[int, int], np.ndarray]:
    """Stored (W, H) as ``candidates.load_resized`` makes it (never upscaled) and the x/y scale full → stored."""
    s = max_side / max(width, height)
    if s >= 1.0:
        return (width, height), np.ones(2)
    size = (round(width * s), round(height * s))
    return size, np.array([size[0] / width, size[1] / height])


def rotation_deg(R: np.ndarray) -> float:
    """Angle of rotation matrix ``R`` in degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def _skew(t: np.ndarray) -> np.ndarray:
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def sampson_normalized(E: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Sampson distance of normalised correspondences to the essential matrix ``E`` (x1ᵀ E x0 = 0)."""
    h0 = np.c_[x0, np.ones(len(x0))]
    h1 = np.c_[x1, np.ones(len(x1))]
    Ex0 = h0 @ E.T
    Etx1 = h1 @ E
    num = np.sum(h1 * Ex0, 1) ** 2
    den = Ex0[:, 0] ** 2 + Ex0[:, 1] ** 2 + Etx1[:, 0] ** 2 + Etx1[:, 1] ** 2
    return np.sqrt(num / np.maximum(den, 1e-18))


def _observations(model: SfmModel, img: SfmImage, cfg: SfmConfig) -> dict:
    """Kept observations of one image: point ids (sorted, unique), stored pixels, reprojection error (stored px),
    camera-frame depth and undistorted normalised coordinates."""
    cam = model.cameras[img.camera]
    size, s = stored_scale(cam.width, cam.height, cfg.max_side)
    has = img.point_ids >= 0
    pid, xy = img.point_ids[has], img.xy[has]
    if len(model.point_ids) == 0:
        pid, xy = pid[:0], xy[:0]
    at = np.minimum(np.searchsorted(model.point_ids, pid), max(len(model.point_ids) - 1, 0))
    known = model.point_ids[at] == pid if len(pid) else np.zeros(0, bool)
    pid, xy, at = pid[known], xy[known], at[known]
    Xc = model.xyz[at] @ img.R.T + img.t
    proj, front = cam.project(Xc)
    err = np.linalg.norm((proj - xy) * s, axis=1)
    norm = cam.normalized(xy)
    ok = front & (err <= cfg.max_reproj_px) & np.isfinite(norm).all(1)
    pid, xy, err, Xc, norm = pid[ok], xy[ok], err[ok], Xc[ok], norm[ok]
    order = np.lexsort((err, pid))  # one observation per point and image: the best-reprojecting one
    first = np.r_[True, pid[order][1:] != pid[order][:-1]] if len(pid) else np.zeros(0, bool)
    keep = order[first]
    pid, xy, err, Xc, norm = pid[keep], xy[keep], err[keep], Xc[keep], norm[keep]
    fx, fy, cx, cy = cam.pinhole()
    K = np.array([[fx * s[0], 0, cx * s[0] - 0.5], [0, fy * s[1], cy * s[1] - 0.5], [0, 0, 1.0]])
    return {"pid": pid, "stored": xy * s - 0.5, "err": err, "depth": Xc[:, 2], "norm": norm,
            "size": size, "K": K, "cam": cam, "focal": float(np.sqrt(K[0, 0] * K[1, 1]))}


def pair_records(model: SfmModel, cfg: SfmConfig) -> list[dict]:
    """Every image pair of ``model`` sharing ≥ ``cfg.min_shared`` well-reprojecting 3-D points, as teacher records
    (points0/points1 in stored pixels plus pose, intrinsics, baselines and the geometric check); none from a model
    of fewer than ``cfg.min_model_images`` images."""
    if len(model.images) < cfg.min_model_images:
        return []
    obs = [_observations(model, im, cfg) for im in model.images]
    out = []
    for i in range(len(model.images)):
        for j in range(i + 1, len(model.images)):
            a, b = obs[i], obs[j]
            shared, ia, ib = np.intersect1d(a["pid"], b["pid"], assume_unique=True, return_indices=True)
            if len(shared) < cfg.min_shared:
                continue
            im0, im1 = model.images[i], model.images[j]
            R = im1.R @ im0.R.T  # cam1_from_cam0
            t = im1.t - R @ im0.t
            tn = float(np.linalg.norm(t))
            E = _skew(t / max(tn, 1e-12)) @ R
            samp = sampson_normalized(E, a["norm"][ia], b["norm"][ib]) * 0.5 * (a["focal"] + b["focal"])
            K0, K1 = a["K"], b["K"]
            F = np.linalg.inv(K1).T @ E @ np.linalg.inv(K0)
            F = F / (np.linalg.norm(F) + 1e-18)
            # triangulation angle of each shared point: between the rays from the two camera centres
            X = model.xyz[np.searchsorted(model.point_ids, shared)]
            c0, c1 = -im0.R.T @ im0.t, -im1.R.T @ im1.t
            r0, r1 = X - c0, X - c1
            cosang = np.sum(r0 * r1, 1) / np.maximum(np.linalg.norm(r0, axis=1) * np.linalg.norm(r1, axis=1), 1e-18)
            tri = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
            depth = np.median(np.r_[a["depth"][ia], b["depth"][ib]])
            out.append({
                "set": model.set, "model": model.model, "image0": im0.name, "image1": im1.name,
                "size0": list(a["size"]), "size1": list(b["size"]), "inliers": int(len(shared)),
                "points0": a["stored"][ia].astype(np.float32), "points1": b["stored"][ib].astype(np.float32),
                "point_ids": shared.astype(np.int64), "reproj0": a["err"][ia].astype(np.float32),
                "reproj1": b["err"][ib].astype(np.float32), "R": R, "t": t, "K0": K0, "K1": K1, "F": F,
                "camera_model0": a["cam"].model, "camera_model1": b["cam"].model,
                "dist0": a["cam"].distortion(), "dist1": b["cam"].distortion(),
                "rotation_deg": rotation_deg(R),  # includes roll about the optical axis; view_angle_deg does not
                "view_angle_deg": float(np.degrees(np.arccos(np.clip(R[2, 2], -1.0, 1.0)))),
                "baseline_ratio": float(tn / max(depth, 1e-12)),
                "tri_angle_deg": float(np.median(tri)), "sampson_median_px": float(np.median(samp)),
                "sampson_p90_px": float(np.percentile(samp, 90)),
                "reproj_median_px": float(np.median(np.r_[a["err"][ia], b["err"][ib]])),
            })
    return out


# ---- pycolmap: reconstruct a set or read a model ---------------------------------------------------------------


def _pycolmap():
    try:
        import pycolmap
    except ImportError:
        raise DmVoError("SfM pairs need pycolmap, which is not installed: pip install 'dm-vo[sfm]'") from None
    return pycolmap


def exif_orientation(path: Path, width: int, height: int) -> int | None:
    """EXIF orientation (1–8; 1 when absent) of an image whose stored pixels are ``width`` × ``height`` (as COLMAP
    reads it, ignoring the tag); None when it does not decode at that size."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            if im.size != (width, height):
                return None
            return int(im.getexif().get(0x0112) or 1)
    except (OSError, ValueError):
        return None


# EXIF orientations that are rotations (OpenCV, hence TeacherPairs, decodes the image turned upright; COLMAP does
# not): the camera-frame rotation about the optical axis that turns COLMAP's camera into the upright one
_UPRIGHT = {1: np.eye(3), 3: np.diag([-1.0, -1.0, 1.0]),
            6: np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]), 8: np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]])}


def upright(cam: SfmCamera, orient: int) -> tuple[SfmCamera, np.ndarray, np.ndarray] | None:
    """The camera as the upright decode sees it, the frame rotation ``Rz`` (x_upright = Rz x_colmap) and the pixel
    map (3×3, COLMAP's continuous pixels); None for a mirroring orientation or a model with tangential terms."""
    if orient == 1:
        return cam, np.eye(3), np.eye(3)
    if orient not in _UPRIGHT or cam.model == "OPENCV":
        return None
    W, H = cam.width, cam.height
    fx, fy, cx, cy = cam.pinhole()
    d = list(cam.distortion())
    if orient == 3:  # turned 180°: (u, v) → (W − u, H − v)
        size, c, f, M = (W, H), (W - cx, H - cy), (fx, fy), [[-1, 0, W], [0, -1, H], [0, 0, 1]]
    elif orient == 6:  # turned 90° clockwise: (u, v) → (H − v, u)
        size, c, f, M = (H, W), (H - cy, cx), (fy, fx), [[0, -1, H], [1, 0, 0], [0, 0, 1]]
    else:  # 8: turned 90° counter-clockwise: (u, v) → (v, W − u)
        size, c, f, M = (H, W), (cy, W - cx), (fy, fx), [[0, 1, 0], [-1, 0, W], [0, 0, 1]]
    params = [f[0], f[1], *c] if cam.model == "PINHOLE" else [f[0], *c, *d]
    return SfmCamera(cam.model, size[0], size[1], np.array(params)), _UPRIGHT[orient], np.array(M, np.float64)


def model_from_pycolmap(rec, set_name: str, prefix: str, photos: Path, index: int = 0,
                        images_total: int = 0) -> SfmModel:
    """``SfmModel`` of a ``pycolmap.Reconstruction`` whose image names are relative to ``photos/prefix``. An image
    with an EXIF rotation is turned upright (keypoints, camera and pose), as ``TeacherPairs`` decodes it; one that
    cannot be (mirrored, other size), or whose camera is implausible (``SfmCamera.bogus``: one NLE tower image got
    f = 0.11 × its side and k = 56), is left out and listed in ``skipped``."""
    raw = {int(cid): SfmCamera(c.model_name, int(c.width), int(c.height), np.array(c.params))
           for cid, c in rec.cameras.items()}
    cams: dict[int, SfmCamera] = {}
    ids: dict[tuple[int, int], int] = {}
    images, skipped = [], []
    for iid in sorted(rec.reg_image_ids()):
        im = rec.images[iid]
        name = f"{prefix}/{im.name}" if prefix else im.name
        cam = raw[int(im.camera_id)]
        orient = exif_orientation(photos / name, cam.width, cam.height)
        up = upright(cam, orient) if orient is not None and not cam.bogus() else None
        if up is None:
            skipped.append(name)
            continue
        ucam, Rz, M = up
        key = (int(im.camera_id), orient)
        if key not in ids:
            ids[key] = len(ids) + 1
            cams[ids[key]] = ucam
        pose = im.cam_from_world()
        xy = np.array([p.xy for p in im.points2D], np.float64).reshape(-1, 2)
        xy = xy @ M[:2, :2].T + M[:2, 2]
        pids = np.array([p.point3D_id if p.has_point3D() else -1 for p in im.points2D], np.int64)
        images.append(SfmImage(name, ids[key], Rz @ np.array(pose.rotation.matrix()),
                               Rz @ np.array(pose.translation), xy, pids))
    pids = np.array(sorted(rec.points3D), np.int64)
    xyz = np.array([rec.points3D[int(k)].xyz for k in pids], np.float64).reshape(-1, 3)
    return SfmModel(set_name, cams, images, pids, xyz, index, images_total or rec.num_images(), skipped)


def read_models(model_dir: Path):
    """The COLMAP models of a folder: the folder itself if it holds cameras/images/points3D, else its numbered
    sub-folders (``0/``, ``1/``, … as the incremental mapper writes them)."""
    pycolmap = _pycolmap()
    model_dir = Path(model_dir)

    def is_model(d: Path) -> bool:
        return any((d / f"images.{e}").is_file() for e in ("bin", "txt"))

    dirs = [model_dir] if is_model(model_dir) else sorted(
        (d for d in model_dir.iterdir() if d.is_dir() and is_model(d)), key=lambda d: (len(d.name), d.name))
    if not dirs:
        raise DmVoError(f"{model_dir}: no COLMAP model (cameras/images/points3D .bin or .txt) found")
    return [pycolmap.Reconstruction(str(d)) for d in dirs]


def reconstruct(image_dir: Path, names: list[str], work: Path, cfg: SfmConfig) -> tuple[list, dict]:
    """COLMAP on the images ``names`` of ``image_dir``: SIFT (CPU, ``max_image_size``, DSP), exhaustive guided
    matching, incremental mapping; the models are written to ``work/models/N`` and returned in that order, with timings."""
    pycolmap = _pycolmap()
    work.mkdir(parents=True, exist_ok=True)
    db = work / "database.db"
    if db.exists():
        db.unlink()
    times = {}
    t0 = time.time()
    eo = pycolmap.FeatureExtractionOptions()
    eo.max_image_size = cfg.max_image_size
    eo.num_threads = cfg.threads
    eo.sift.max_num_features = cfg.max_features
    eo.sift.domain_size_pooling = cfg.domain_size_pooling
    ro = pycolmap.ImageReaderOptions()
    ro.camera_model = cfg.camera_model
    pycolmap.extract_features(db, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.AUTO,
                              reader_options=ro, extraction_options=eo, device=pycolmap.Device.cpu)
    times["extract_s"] = round(time.time() - t0, 1)
    t0 = time.time()
    mo = pycolmap.FeatureMatchingOptions()
    mo.num_threads = cfg.threads
    mo.guided_matching = cfg.guided_matching
    pycolmap.match_exhaustive(db, matching_options=mo, device=pycolmap.Device.cpu)
    times["match_s"] = round(time.time() - t0, 1)
    t0 = time.time()
    io = pycolmap.IncrementalPipelineOptions()
    io.num_threads = cfg.threads
    io.random_seed = cfg.seed
    io.max_runtime_seconds = int(cfg.mapper_seconds)
    (work / "models").mkdir(exist_ok=True)
    recs = pycolmap.incremental_mapping(db, image_dir, work / "models", options=io)
    times["map_s"] = round(time.time() - t0, 1)
    db.unlink()
    return [recs[k] for k in sorted(recs)], times


def sfm_sets(photos: Path, wanted: list[str] | None) -> list[tuple[str, Path, list[str]]]:
    """Photo sets (set name, folder, image names in it) under ``photos``: each folder of images below the given
    folders or set names (default: every ``mv_*`` set but mv_demo_pairs); evaluation sets are refused."""
    from dm_vo.teacher_pairs.candidates import EXCLUDED, image_sets

    photos = Path(photos)
    if not photos.is_dir():
        raise DmVoError(f"{photos}: photos directory not found; pass --photos pointing at ../shared/data/photos")
    root = photos.resolve()
    tops: list[Path] = []
    if not wanted:
        tops = [p for p in sorted(photos.iterdir()) if p.is_dir() and p.name.startswith("mv_")
                and p.name not in NOT_SETS]
    for w in wanted or []:
        p = Path(w)
        cand = p if p.is_dir() else photos / w
        if not cand.is_dir():
            raise DmVoError(f"{w}: not a folder, nor a set under {photos}; give a photo-set folder or set name")
        try:
            rel = cand.resolve().relative_to(root)
        except ValueError:
            raise DmVoError(f"{w}: not inside the photos root {photos}; the pairs name images relative to it, so "
                            "pass --photos as the folder above the sets") from None
        if rel.parts and rel.parts[0].startswith(EXCLUDED):
            raise DmVoError(f"{w}: an evaluation set; it is never training material")
        tops.append(photos / rel)
    out, seen = [], set()
    for top in tops:
        for set_name, folder, imgs in image_sets(photos, top):
            if set_name in seen or len(imgs) < 2:
                continue
            seen.add(set_name)
            out.append((set_name, folder, [Path(i).name for i in imgs]))
    if not out:
        raise DmVoError(f"{photos}: no photo set with at least 2 images in {', '.join(wanted or ['mv_*'])}")
    return out


def _slug(set_name: str) -> str:
    return set_name.replace("/", "__")


def set_stats(recs: list[dict]) -> dict:
    """Pairs per rotation bucket, median correspondences, median Sampson error (px) of a set's pairs."""
    rot = np.array([r["rotation_deg"] for r in recs])
    view = np.array([r["view_angle_deg"] for r in recs])

    def buckets(a: np.ndarray) -> dict:
        return {f"{lo}-{hi}" if hi is not None else f">{lo}": int(((a >= lo) & (a < (hi or np.inf))).sum())
                for lo, hi in ROTATION_BUCKETS}

    return {"pairs": len(recs), "rotation_buckets": buckets(rot), "view_angle_buckets": buckets(view),
            "median_correspondences": float(np.median([r["inliers"] for r in recs])) if recs else 0.0,
            "median_sampson_px": float(np.median([r["sampson_median_px"] for r in recs])) if recs else 0.0,
            "median_reproj_px": float(np.median([r["reproj_median_px"] for r in recs])) if recs else 0.0,
            "median_rotation_deg": float(np.median(rot)) if recs else 0.0,
            "max_rotation_deg": float(rot.max()) if recs else 0.0}


def write_pairs(out: Path, photos: Path, models: dict[str, list[SfmModel]], cfg: SfmConfig,
                set_info: dict[str, dict] | None = None, colmap_dirs: dict[str, Path] | None = None,
                log=print) -> dict:
    """Pairs of every model (``pair_records``) written atomically to ``out`` as the teacher format, the COLMAP
    model folders of ``colmap_dirs`` copied to ``out/colmap/<set>/models``; returns the index."""
    from dm_vo.atomic import atomic_dir
    from matcher.train.realmv_data import FORMAT

    recs: list[dict] = []
    stats: dict[str, dict] = {}
    with atomic_dir(out, command=MARKER_COMMAND) as tmp:
        (tmp / "pairs").mkdir()
        for set_name, set_models in models.items():
            set_recs = [r for m in set_models for r in pair_records(m, cfg)]
            for r in set_recs:
                fname = f"pairs/{len(recs):05d}.npz"
                arrays = {k: v for k, v in r.items() if isinstance(v, np.ndarray)}
                np.savez_compressed(
                    tmp / fname, **arrays, image0=np.array(r["image0"]), image1=np.array(r["image1"]),
                    size0=np.array(r["size0"], np.int32), size1=np.array(r["size1"], np.int32),
                    inliers=np.array(r["inliers"], np.int32), source=np.full(r["inliers"], SOURCE_SFM, np.int8),
                    set=np.array(set_name), camera_model0=np.array(r["camera_model0"]),
                    camera_model1=np.array(r["camera_model1"]), rotation_deg=np.array(r["rotation_deg"]),
                )
                recs.append({"file": fname, **{k: v for k, v in r.items() if not isinstance(v, np.ndarray)}})
            st = {"images": max([m.images_total for m in set_models], default=0),
                  "registered": sum(len(m.images) + len(m.skipped) for m in set_models), "models": len(set_models),
                  "skipped_images": [n for m in set_models for n in m.skipped],
                  **(set_info or {}).get(set_name, {}), **set_stats(set_recs)}
            stats[set_name] = st
            src = (colmap_dirs or {}).get(set_name)
            if src is not None and src.is_dir():
                shutil.copytree(src, tmp / "colmap" / _slug(set_name) / "models")
            log(f"{set_name:36s} images {st['images']:3d}  registered {st['registered']:3d}  pairs {st['pairs']:4d}")
        index = {"format": FORMAT, "teacher": "sfm", "photos_root": str(photos),
                 "photos_root_abs": str(Path(photos).resolve()), "config": asdict(cfg), "pairs": recs,
                 "sets": stats, "kept": len(recs)}
        (tmp / "index.json").write_text(json.dumps(index, indent=1))
    return index


def build_sfm(photos: Path, out: Path, cfg: SfmConfig, sets: list[str] | None = None, reuse: Path | None = None,
              log=print) -> dict:
    """Reconstruct each set with COLMAP (or reuse ``reuse/colmap/<set>/models`` from an earlier build), turn its
    tracks into pairs and write ``out`` atomically (``pairs/``, ``index.json``, the COLMAP models in ``colmap/``)."""
    photos = Path(photos)
    todo = sfm_sets(photos, sets)
    _pycolmap()  # fail before any work when it is missing
    models: dict[str, list[SfmModel]] = {}
    info: dict[str, dict] = {}
    dirs: dict[str, Path] = {}
    t_all = time.time()
    with tempfile.TemporaryDirectory(prefix="dmvo-sfm-") as scratch:
        for set_name, folder, names in todo:
            t0 = time.time()
            prev = reuse / "colmap" / _slug(set_name) / "models" if reuse is not None else None
            if prev is not None and prev.is_dir() and any(prev.iterdir()):
                work = Path(scratch) / _slug(set_name)
                shutil.copytree(prev, work / "models")
                recs, times = read_models(work / "models"), {"reused": True}
            else:
                work = Path(scratch) / _slug(set_name)
                recs, times = reconstruct(folder, names, work, cfg)
            prefix = str(folder.relative_to(photos))
            models[set_name] = [model_from_pycolmap(r, set_name, prefix, photos, k, len(names))
                                for k, r in enumerate(recs)]
            info[set_name] = {"images": len(names), **times, "seconds": round(time.time() - t0, 1)}
            dirs[set_name] = work / "models"
            log(f"{set_name:36s} {len(names)} images, {sum(len(m.images) for m in models[set_name])} registered in "
                f"{len(recs)} model(s), {info[set_name]['seconds']:.0f} s")
        index = write_pairs(out, photos, models, cfg, info, dirs, log=lambda s: None)
    index["seconds"] = round(time.time() - t_all, 1)
    return index
