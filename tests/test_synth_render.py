"""Renderer geometry: exact depth, and ground-truth reprojection landing on the same texture point."""

from __future__ import annotations

import numpy as np
import pytest

from dm_vo.geometry.transforms import invert_pose
from dm_vo.synth import make_sequence
from dm_vo.synth.render import Renderer
from dm_vo.synth.scene import Box, Scene
from dm_vo.synth.textures import procedural_texture
from dm_vo.synth.trajectory import look_rotation
from dm_vo.types import Intrinsics


def _reproject_errors(seq, i: int, j: int, n: int = 4000, seed: int = 0, renders=None):
    """Pixels of frame i moved into frame j with GT depth and poses; the surface point frame j renders there,
    compared with the one frame i rendered, in frame-j pixels. Returns (errors, fraction of pixels tested)."""
    ri, rj = renders if renders is not None else (seq.render(i), seq.render(j))
    K = seq.intrinsics
    H, W = ri.depth.shape
    rng = np.random.default_rng(seed)
    v = rng.integers(0, H, n)
    u = rng.integers(0, W, n)
    z = ri.depth[v, u].astype(np.float64)
    X_c = np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], 1)
    T_ji = invert_pose(seq.poses[j]) @ seq.poses[i]
    Y = X_c @ T_ji[:3, :3].T + T_ji[:3, 3]
    x = K.fx * Y[:, 0] / Y[:, 2] + K.cx
    y = K.fy * Y[:, 1] / Y[:, 2] + K.cy
    ok = (Y[:, 2] > 0.1) & (x >= 1) & (x < W - 2) & (y >= 1) & (y < H - 2)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    sid_i = ri.surface_id[v, u]
    # unoccluded and away from edges: the 3x3 block around the landing point is all the same surface
    for dy in (-1, 0, 1, 2):
        for dx in (-1, 0, 1, 2):
            ok &= rj.surface_id[np.clip(y0 + dy, 0, H - 1), np.clip(x0 + dx, 0, W - 1)] == sid_i
    idx = np.flatnonzero(ok)
    x, y, x0, y0 = x[idx], y[idx], x0[idx], y0[idx]
    fx_, fy_ = x - x0, y - y0
    st = rj.st
    s00, s10, s01, s11 = st[y0, x0], st[y0, x0 + 1], st[y0 + 1, x0], st[y0 + 1, x0 + 1]
    st_j = (s00 * ((1 - fx_) * (1 - fy_))[:, None] + s10 * (fx_ * (1 - fy_))[:, None]
            + s01 * ((1 - fx_) * fy_)[:, None] + s11 * (fx_ * fy_)[:, None])
    # local Jacobian d(st)/d(pixel) in frame j, to express the surface-point difference in pixels
    J = np.stack([s10 - s00, s01 - s00], axis=-1)  # [n, 2(st), 2(px)]
    diff = ri.st[v[idx], u[idx]] - st_j
    err_px = np.linalg.norm(np.linalg.solve(J, diff[..., None])[..., 0], axis=1)
    return err_px, idx.size / n


@pytest.mark.parametrize("seed,gap", [(0, 3), (1, 10), (2, 25)])
def test_reprojection_lands_on_same_texture_point(seed, gap):
    seq = make_sequence(gap + 1, size=(160, 120), seed=seed, textures="procedural", clean=True, speed=0.6)
    err, frac = _reproject_errors(seq, 0, gap)
    assert frac > 0.3, f"too few unoccluded reprojections ({frac:.2f}); the motion is larger than intended"
    assert np.max(err) < 0.5, f"max reprojection error {np.max(err):.3f} px"
    assert np.median(err) < 0.05


def test_reprojection_check_detects_a_wrong_pose():
    """The same check with 5 cm of error in the ground truth of frame j fails (the test can fail)."""
    seq = make_sequence(6, size=(160, 120), seed=4, textures="procedural", clean=True)
    renders = (seq.render(0), seq.render(5))
    seq.poses[5, :3, 3] += np.array([0.05, 0.0, 0.0])
    err, _ = _reproject_errors(seq, 0, 5, renders=renders)
    assert np.median(err) > 1.0


def _one_box_scene(face_dist: float = 2.0) -> Scene:
    rng = np.random.default_rng(0)
    tex = [procedural_texture(rng, 64)]
    room = Box(np.array([0.0, 0.0, 1.5]), np.eye(3), np.array([5.0, 5.0, 1.5]), (0,) * 6, inside=True)
    box = Box(np.array([face_dist + 0.5, 0.0, 1.5]), np.eye(3), np.array([0.5, 0.5, 0.5]), (0,) * 6)
    return Scene([room, box], tex, light=np.array([0.0, 0.0, 2.9]))


def test_depth_is_exact_along_optical_axis():
    """A camera at (0,0,1.5) looking along +x at a box face 2 m away: depth is exactly 2 m on the face."""
    K = Intrinsics(100.0, 100.0, 63.5, 47.5, 128, 96)
    r = Renderer(_one_box_scene(2.0), K)
    pose = np.eye(4)
    pose[:3, :3] = look_rotation(0.0, 0.0, 0.0)
    pose[:3, 3] = [0.0, 0.0, 1.5]
    out = r.render(pose)
    face = out.surface_id == 6 * 1 + 0  # box 1, face -x
    assert face[48, 64] and face.sum() > 1000
    np.testing.assert_allclose(out.depth[face], 2.0, rtol=1e-6)
    # a pixel seeing the far wall (x = +5): depth 5 m along z
    wall = out.surface_id == 1
    assert wall.any()
    np.testing.assert_allclose(out.depth[wall], 5.0, rtol=1e-6)
    assert np.all(out.depth > 0)


def test_surface_coordinates_map_back_to_the_rendered_3d_point():
    seq = make_sequence(2, size=(96, 72), seed=5, textures="procedural", clean=True)
    out = seq.render(1)
    K = seq.intrinsics
    v, u = np.mgrid[0:72, 0:96]
    z = out.depth.astype(np.float64)
    Xc = np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], -1).reshape(-1, 3)
    Xw = Xc @ seq.poses[1][:3, :3].T + seq.poses[1][:3, 3]
    P = seq.scene.surface_point(out.surface_id.ravel(), out.st.reshape(-1, 2))
    assert np.max(np.linalg.norm(P - Xw, axis=1)) < 1e-5
