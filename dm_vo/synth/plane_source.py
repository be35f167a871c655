"""``PlaneSource``: an endless, cheap synthetic RGB-D sequence for long VO runs (benchmarks): a textured plane
seen by a camera moving on a closed loop, each frame rendered by one ``warpPerspective``, with exact depth and
ground-truth pose."""

from __future__ import annotations

from typing import Iterator

import cv2
import numpy as np

from dm_vo.geometry.transforms import make_pose
from dm_vo.types import Frame, Intrinsics


class PlaneSource:
    """Endless-texture plane z = ``depth`` (world), camera circling in front of it; images, depth and GT pose."""

    path = "synthetic-plane"

    def __init__(self, n_frames: int, size: tuple[int, int] = (320, 240), depth: float = 2.0, seed: int = 0):
        self.n = int(n_frames)
        self.w, self.h = size
        self.depth = float(depth)
        f = 0.9 * self.w
        self.intr = Intrinsics(f, f, (self.w - 1) / 2, (self.h - 1) / 2, self.w, self.h)
        rng = np.random.default_rng(seed)
        tex = rng.integers(0, 256, (96, 96), dtype=np.uint8)
        tex = cv2.resize(tex, (1536, 1536), interpolation=cv2.INTER_CUBIC)
        self.tex = cv2.GaussianBlur(tex, (0, 0), 1.2)
        self.tex_m = 4.0  # the texture covers 4 m x 4 m of the plane, centred on the origin
        K = self.intr.K
        u, v = np.meshgrid(np.arange(self.w, dtype=np.float32), np.arange(self.h, dtype=np.float32))
        self._rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # per pixel, fixed

    def length_hint(self) -> int:
        return self.n

    def pose(self, i: int) -> np.ndarray:
        a = 2 * np.pi * i / 600.0  # one loop every 600 frames
        c = np.array([0.4 * np.cos(a), 0.3 * np.sin(2 * a), 0.15 * np.sin(a)])
        yaw, pitch = 0.12 * np.sin(a), 0.08 * np.cos(a)
        R = cv2.Rodrigues(np.array([pitch, yaw, 0.05 * np.sin(3 * a)]))[0]
        return make_pose(R, c)

    def render(self, T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Image and depth (along z, metres) of the plane seen from camera-to-world pose ``T_wc``."""
        K = self.intr.K
        R, c = T_wc[:3, :3], T_wc[:3, 3]
        # Plane point (X, Y, depth) -> camera: x_c = R^T (X - c). Texture pixel (u, v) <-> plane (X, Y).
        s = self.tex.shape[0] / self.tex_m
        A = np.array([[1 / s, 0, -self.tex_m / 2], [0, 1 / s, -self.tex_m / 2], [0, 0, 1.0]])  # tex px -> (X, Y, 1)
        M = R.T @ np.array([[1, 0, -c[0]], [0, 1, -c[1]], [0, 0, self.depth - c[2]]])  # (X, Y, 1) -> camera
        H = K @ M @ A
        img = cv2.warpPerspective(self.tex, H, (self.w, self.h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        # Depth along z of each pixel's ray hitting the plane.
        rw_z = self._rays @ R[2, :].astype(np.float32)
        lam = (self.depth - c[2]) / np.maximum(rw_z, 1e-6)
        return img, lam.astype(np.float32)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(self.n):
            T = self.pose(i)
            img, depth = self.render(T)
            yield Frame(i, i / 30.0, img, self.intr, depth, T, name=f"plane_{i:05d}")
