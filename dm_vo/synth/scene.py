"""Synthetic indoor scenes: a textured room (seen from inside) with oriented cuboids and thin planes.

World frame: z up, metres. Every object is an oriented box; its six faces are the surfaces. Surface id
``6 * box_index + face`` with face ``2 * axis + side`` (side 0 = the face at -half, 1 = at +half). A point on a
face has surface coordinates (s, t) in metres from the face corner along the two other box axes in increasing order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dm_vo.synth.textures import Texture, pick_textures


@dataclass
class Box:
    """An oriented box. ``R`` maps box coordinates to world (columns are the box axes)."""

    center: np.ndarray
    R: np.ndarray
    half: np.ndarray
    textures: tuple[int, ...]  # texture index per face (6)
    texels_per_metre: float = 400.0
    inside: bool = False  # the room: rays start inside and hit its inner faces
    tex_offset: tuple[float, float] = (0.0, 0.0)  # texels, shifts the texture on every face

    def corners(self) -> np.ndarray:
        """The 8 corners in world coordinates, [8, 3]."""
        s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=float)
        return self.center[None, :] + (s * self.half[None, :]) @ self.R.T

    def contains(self, p: np.ndarray, margin: float = 0.0) -> bool:
        q = self.R.T @ (np.asarray(p, dtype=float) - self.center)
        return bool(np.all(np.abs(q) <= self.half + margin))


@dataclass
class Scene:
    boxes: list[Box]
    textures: list[Texture]
    light: np.ndarray  # point light position (world)
    ambient: float = 0.55
    free_center: np.ndarray = field(default_factory=lambda: np.zeros(3))  # where the camera may move
    free_radius: np.ndarray = field(default_factory=lambda: np.ones(3))  # half-axes of the free ellipsoid

    @property
    def room(self) -> Box:
        return self.boxes[0]

    def surface_point(self, sid: np.ndarray, st: np.ndarray) -> np.ndarray:
        """World points [N,3] from surface ids [N] and surface coordinates [N,2] (inverse of the renderer's uv)."""
        sid = np.asarray(sid)
        st = np.asarray(st, dtype=float)
        out = np.zeros((len(sid), 3))
        for b_idx in np.unique(sid // 6):
            box = self.boxes[int(b_idx)]
            for face in range(6):
                m = sid == b_idx * 6 + face
                if not np.any(m):
                    continue
                a, side = divmod(face, 2)
                u_ax, v_ax = [k for k in range(3) if k != a]
                q = np.zeros((int(m.sum()), 3))
                q[:, a] = box.half[a] if side else -box.half[a]
                q[:, u_ax] = st[m, 0] - box.half[u_ax]
                q[:, v_ax] = st[m, 1] - box.half[v_ax]
                out[m] = box.center[None, :] + q @ box.R.T
        return out


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_scene(rng: np.random.Generator, n_objects: int = 10, texture_source: str = "auto", photo_dir=None,
               texture_size: int = 512) -> Scene:
    """A random room 4-7 m x 4-7 m x 2.5-3.2 m with ``n_objects`` cuboids / thin panels around a free central zone.

    Objects stay out of the camera's free zone (an ellipsoid around the room centre at eye height), so a
    trajectory inside that zone never enters an object and always sees structure at 0.5-6 m.
    """
    Lx, Ly, H = rng.uniform(4.0, 7.0), rng.uniform(4.0, 7.0), rng.uniform(2.5, 3.2)
    n_tex = 6 + 2 * n_objects
    textures = pick_textures(rng, n_tex, texture_source, photo_dir, texture_size)
    room_tex = tuple(int(i) for i in rng.permutation(n_tex)[:6])
    room = Box(np.array([0.0, 0.0, H / 2]), np.eye(3), np.array([Lx / 2, Ly / 2, H / 2]), room_tex,
               texels_per_metre=float(rng.uniform(150, 300)), inside=True,
               tex_offset=(float(rng.uniform(0, 500)), float(rng.uniform(0, 500))))
    free_c = np.array([0.0, 0.0, 1.4])
    free_r = np.array([min(1.0, Lx / 2 - 1.6), min(1.0, Ly / 2 - 1.6), 0.25])
    free_r[:2] = np.maximum(free_r[:2], 0.3)
    boxes = [room]
    attempts = 0
    while len(boxes) < n_objects + 1 and attempts < 400:
        attempts += 1
        kind = rng.random()
        yaw = rng.uniform(-np.pi, np.pi)
        if kind < 0.25:  # thin panel on / near a wall (poster, picture, door)
            wall = int(rng.integers(4))
            w, h = rng.uniform(0.5, 1.5), rng.uniform(0.4, 1.4)
            z = rng.uniform(h / 2 + 0.3, H - h / 2 - 0.1)
            gap = rng.uniform(0.005, 0.08)
            if wall < 2:
                x = (Lx / 2 - gap - 0.01) * (1 if wall else -1)
                y = rng.uniform(-Ly / 2 + w / 2 + 0.05, Ly / 2 - w / 2 - 0.05)
                half = np.array([0.01, w / 2, h / 2])
            else:
                y = (Ly / 2 - gap - 0.01) * (1 if wall == 3 else -1)
                x = rng.uniform(-Lx / 2 + w / 2 + 0.05, Lx / 2 - w / 2 - 0.05)
                half = np.array([w / 2, 0.01, h / 2])
            center, R = np.array([x, y, z]), np.eye(3)
        else:  # cuboid standing on the floor or floating (shelf, cabinet, table top)
            half = np.array([rng.uniform(0.15, 0.6), rng.uniform(0.15, 0.6), rng.uniform(0.1, 0.8)])
            on_floor = rng.random() < 0.7
            z = half[2] if on_floor else rng.uniform(0.5 + half[2], H - 0.3 - half[2])
            ang = rng.uniform(-np.pi, np.pi)
            rad_x, rad_y = Lx / 2 - 0.3, Ly / 2 - 0.3
            r = rng.uniform(0.55, 0.95)
            center = np.array([np.cos(ang) * rad_x * r, np.sin(ang) * rad_y * r, z])
            R = _rot_z(yaw)
        box = Box(center, R, half, tuple(int(i) for i in rng.integers(0, n_tex, 6)),
                  texels_per_metre=float(rng.uniform(300, 700)),
                  tex_offset=(float(rng.uniform(0, 500)), float(rng.uniform(0, 500))))
        if not _fits(box, room, boxes[1:], free_c, free_r):
            continue
        boxes.append(box)
    light = np.array([rng.uniform(-Lx / 4, Lx / 4), rng.uniform(-Ly / 4, Ly / 4), H - 0.2])
    return Scene(boxes, textures, light, ambient=float(rng.uniform(0.45, 0.65)), free_center=free_c, free_radius=free_r)


def _fits(box: Box, room: Box, others: list[Box], free_c: np.ndarray, free_r: np.ndarray) -> bool:
    """Inside the room, clear of the camera's free zone (+0.5 m), not overlapping others (bounding circles)."""
    c = box.corners()
    if np.any(np.abs(c[:, :2]) > room.half[None, :2] - 0.005) or np.any(c[:, 2] < -1e-9) or np.any(c[:, 2] > 2 * room.half[2]):
        return False
    # distance from the free ellipsoid, conservatively with the box's bounding radius
    rad = float(np.linalg.norm(box.half))
    d = (box.center[:2] - free_c[:2]) / (free_r[:2] + 0.5 + rad)
    if np.sum(d * d) < 1.0:
        return False
    for o in others:
        if np.linalg.norm(o.center - box.center) < 0.9 * (np.linalg.norm(o.half) + rad):
            return False
    return True
