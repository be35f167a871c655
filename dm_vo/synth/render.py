"""Vectorised numpy ray casting of a ``Scene``: colour, exact depth, per-pixel surface id and surface coordinates.

All rays of a pinhole camera share its centre, so each box is intersected in its own frame with the slab method
(one 3x3 transform of the pixel directions per box, restricted to the box's image bounding rectangle). Directions
are ``K^-1 [u, v, 1]`` (unit z), so the ray parameter of a hit is its depth along the optical axis.
Textures are sampled bilinearly (cv2.remap) from the mip level closest to each pixel's footprint.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dm_vo.synth.scene import Box, Scene
from dm_vo.types import Intrinsics


@dataclass
class RenderOutput:
    image: np.ndarray  # uint8 [H,W,3] BGR, noise-free
    depth: np.ndarray  # float32 [H,W] metres along the optical axis (always > 0 inside a room)
    surface_id: np.ndarray  # int32 [H,W], 6 * box + face
    st: np.ndarray  # float64 [H,W,2] surface coordinates in metres


class Renderer:
    """Renders one scene for one camera; reuse it across the frames of a sequence (it caches pixel rays)."""

    def __init__(self, scene: Scene, intrinsics: Intrinsics, shading: bool = True):
        self.scene = scene
        self.K = intrinsics
        W, H = intrinsics.width, intrinsics.height
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        self.dirs = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy,
                              np.ones_like(u)], axis=-1)  # [H,W,3] camera frame, z = 1
        self.x32 = self.dirs[..., 0].astype(np.float32)
        self.y32 = self.dirs[..., 1].astype(np.float32)
        self.xf = self.dirs[..., 0].ravel()
        self.yf = self.dirs[..., 1].ravel()
        self.xf32 = self.x32.ravel()
        self.yf32 = self.y32.ravel()
        self.shading = shading
        self.focal = float(np.sqrt(intrinsics.fx * intrinsics.fy))

    # ------------------------------------------------------------------ geometry
    def _bbox(self, box: Box, T_cw: np.ndarray) -> tuple[int, int, int, int] | None:
        """Pixel rectangle (x0, y0, x1, y1) that contains the box's image, or the whole image; None if behind."""
        W, H = self.K.width, self.K.height
        pc = box.corners() @ T_cw[:3, :3].T + T_cw[:3, 3]
        if np.all(pc[:, 2] <= 1e-6):
            return None
        if np.any(pc[:, 2] <= 0.05):
            return (0, 0, W, H)
        x = self.K.fx * pc[:, 0] / pc[:, 2] + self.K.cx
        y = self.K.fy * pc[:, 1] / pc[:, 2] + self.K.cy
        x0, x1 = max(0, int(np.floor(x.min())) - 1), min(W, int(np.ceil(x.max())) + 2)
        y0, y1 = max(0, int(np.floor(y.min())) - 1), min(H, int(np.ceil(y.max())) + 2)
        if x0 >= x1 or y0 >= y1:
            return None
        return (x0, y0, x1, y1)

    @staticmethod
    def _slab(x: np.ndarray, y: np.ndarray, M: np.ndarray, o: np.ndarray, half: np.ndarray, inside: bool):
        """Ray/box hits in the box frame for rays o + t * M @ (x, y, 1): (t, face); t = inf where missed.

        Planar float32 arrays per axis (no small trailing axes) keep this fast.
        """
        M = M.astype(np.float32)
        t = face = tfar = None
        with np.errstate(divide="ignore", invalid="ignore"):
            for a in range(3):
                d = M[a, 0] * x + M[a, 1] * y + M[a, 2]
                inv = np.float32(1.0) / d
                t1 = np.float32(-half[a] - o[a]) * inv
                t2 = np.float32(half[a] - o[a]) * inv
                if inside:  # exit distance: the nearest far plane
                    hi = np.maximum(t1, t2)
                    f = np.where(d > 0, 2 * a + 1, 2 * a).astype(np.int32)
                    if t is None:
                        t, face = hi, f
                    else:
                        m = hi < t
                        t = np.where(m, hi, t)
                        face = np.where(m, f, face)
                else:  # entry distance: the farthest near plane, valid if before the nearest far plane
                    lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
                    f = np.where(d < 0, 2 * a + 1, 2 * a).astype(np.int32)
                    if t is None:
                        t, face, tfar = lo, f, hi
                    else:
                        m = lo > t
                        t = np.where(m, lo, t)
                        face = np.where(m, f, face)
                        tfar = np.minimum(tfar, hi)
        if inside:
            t = np.where(np.isfinite(t) & (t > 0), t, np.inf)
        else:
            t = np.where((t <= tfar) & (t > 1e-4), t, np.inf)
        return t, face

    def cast(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Float32 hit depth [H,W] and surface id [H,W] int32 (the nearest surface) for camera-to-world ``pose``."""
        H, W = self.K.height, self.K.width
        R_wc, c = pose[:3, :3], pose[:3, 3]
        T_cw = np.linalg.inv(pose)
        best_t = np.full((H, W), np.inf, dtype=np.float32)
        sid = np.full((H, W), -1, dtype=np.int32)
        for b, box in enumerate(self.scene.boxes):
            bb = (0, 0, W, H) if box.inside else self._bbox(box, T_cw)
            if bb is None:
                continue
            x0, y0, x1, y1 = bb
            M = box.R.T @ R_wc
            o = box.R.T @ (c - box.center)
            t, face = self._slab(self.x32[y0:y1, x0:x1], self.y32[y0:y1, x0:x1], M, o, box.half, box.inside)
            cur = best_t[y0:y1, x0:x1]
            m = t < cur
            cur[m] = t[m]
            sid[y0:y1, x0:x1][m] = 6 * b + face[m]
        return best_t, sid

    def _groups(self, sid: np.ndarray) -> dict[int, np.ndarray]:
        """Flat pixel indices per surface id (one radix sort instead of a mask per surface)."""
        flat = sid.ravel().astype(np.int16)
        order = np.argsort(flat, kind="stable")
        ids, starts = np.unique(flat[order], return_index=True)
        ends = np.append(starts[1:], flat.size)
        return {int(i): order[a:b] for i, a, b in zip(ids, starts, ends) if i >= 0}

    def shade_surfaces(self, pose: np.ndarray, sid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact depth [H,W] (float64), surface coordinates st [H,W,2] (float64 metres) and the shaded colour
        image for the surface ids from ``cast``, one pass per visible surface."""
        R_wc, c = pose[:3, :3], pose[:3, 3]
        H, W = sid.shape
        depth = np.zeros(H * W)
        st = np.zeros((H * W, 2))
        out = np.zeros((H * W, 3), dtype=np.float32)
        f32 = np.float32
        for s, idx in self._groups(sid).items():
            b, face = divmod(s, 6)
            box = self.scene.boxes[b]
            tex = self.scene.textures[box.textures[face]]
            M = box.R.T @ R_wc
            o = box.R.T @ (c - box.center)
            a, side = divmod(face, 2)
            u_ax, v_ax = [k for k in range(3) if k != a]
            x, y = self.xf[idx], self.yf[idx]
            plane = box.half[a] if side else -box.half[a]
            d_a = M[a, 0] * x + M[a, 1] * y + M[a, 2]
            t = (plane - o[a]) / d_a  # exact depth of the hit on this face's plane
            su = o[u_ax] + t * (M[u_ax, 0] * x + M[u_ax, 1] * y + M[u_ax, 2])
            sv = o[v_ax] + t * (M[v_ax, 0] * x + M[v_ax, 1] * y + M[v_ax, 2])
            depth[idx] = t
            st[idx, 0] = su + box.half[u_ax]
            st[idx, 1] = sv + box.half[v_ax]
            # colour in float32: texel coordinates, mip level from the pixel footprint, bilinear lookup, shading
            t32, su32, sv32 = t.astype(f32), su.astype(f32), sv.astype(f32)
            x32, y32 = self.xf32[idx], self.yf32[idx]
            dn = np.sqrt(x32 * x32 + y32 * y32 + f32(1.0))  # |d| is rotation invariant
            cos = np.abs(d_a.astype(f32)) / dn
            # texels spanned by one pixel: metres per pixel (depth * |d| / f, stretched by 1/cos) * texels/metre
            fp = t32 * dn * f32(box.texels_per_metre / self.focal) / np.sqrt(np.maximum(cos, f32(1e-3)))
            lev = np.clip(np.rint(np.log2(np.maximum(fp, f32(1e-6)))), 0, len(tex.levels) - 1).astype(np.int32)
            tpm = f32(box.texels_per_metre)
            u = _mirror((su32 + f32(box.half[u_ax])) * tpm + f32(box.tex_offset[0]), tex.width)
            v = _mirror((sv32 + f32(box.half[v_ax])) * tpm + f32(box.tex_offset[1]), tex.height)
            col = np.empty((idx.size, 3), np.float32)
            counts = np.bincount(lev, minlength=len(tex.levels))
            for L in np.flatnonzero(counts):
                m = lev == L if counts[L] < idx.size else slice(None)
                img = tex.levels[int(L)]
                sx = f32(img.shape[1] / tex.width)
                sy = f32(img.shape[0] / tex.height)
                col[m] = _sample(img, (u[m] + f32(0.5)) * sx - f32(0.5), (v[m] + f32(0.5)) * sy - f32(0.5))
            if self.shading:
                sign = (1.0 if side else -1.0) * (-1.0 if box.inside else 1.0)  # outward normal along axis a
                l_box = (box.R.T @ (self.scene.light - box.center)).astype(np.float64)
                la = f32(l_box[a] - plane)
                lu, lv = f32(l_box[u_ax]) - su32, f32(l_box[v_ax]) - sv32
                dist = np.sqrt(la * la + lu * lu + lv * lv)
                lam = np.clip(f32(sign) * la / dist, 0, 1)
                amb = f32(self.scene.ambient)
                col *= (amb + (1 - amb) * lam * np.minimum(f32(1.0), f32(2.5) / np.maximum(dist, f32(1e-3))))[:, None]
            out[idx] = col
        image = np.clip(out + 0.5, 0, 255).astype(np.uint8).reshape(H, W, 3)
        return depth.reshape(H, W), st.reshape(H, W, 2), image

    def render(self, pose: np.ndarray) -> RenderOutput:
        """Render the scene seen from camera-to-world ``pose`` (OpenCV camera axes)."""
        _, sid = self.cast(pose)
        depth, st, image = self.shade_surfaces(pose, sid)
        return RenderOutput(image, depth.astype(np.float32), sid, st)


def _sample(img: np.ndarray, x: np.ndarray, y: np.ndarray, cols: int = 1024) -> np.ndarray:
    """Bilinear samples [N,3] of ``img`` at (x, y); cv2.remap wants maps under 32767 columns, so fold them."""
    n = x.size
    rows = -(-n // cols)
    mx = np.zeros(rows * cols, np.float32)
    my = np.zeros(rows * cols, np.float32)
    mx[:n], my[:n] = x, y
    col = cv2.remap(img, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REFLECT_101)
    return col.reshape(rows * cols, -1)[:n].astype(np.float32)


def _mirror(x: np.ndarray, n: int) -> np.ndarray:
    """Mirrored repeat of texel coordinate ``x`` into [0, n-1] (seamless tiling)."""
    p = np.float32(2.0 * (n - 1))
    m = np.mod(x, p)
    return np.where(m > n - 1, p - m, m)
