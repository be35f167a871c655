"""Check a built teacher-pair directory by eye and by numbers: valid-token statistics of the training samples
``matcher.train.realmv_data.TeacherPairs`` makes from it, and side-by-side pictures of a few of them."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from dm_vo.atomic import atomic_path
from dm_vo.errors import DmVoError


def report(teacher_root: Path, photos: Path, out: Path, n_viz: int = 3, n_stats: int = 200,
           size: tuple[int, int] = (320, 240), seed: int = 0, n_lines: int = 16) -> dict:
    """Valid-token statistics of ``TeacherPairs`` samples and ``n_viz`` side-by-side pictures (lines join a subset
    of valid token warps A→B), so the pseudo warp can be checked by eye."""
    from matcher.train.realmv_data import TeacherPairs, read_teacher_index, resolve_photos_root
    from matcher.train.supervision import token_centers_np

    recs, idx = read_teacher_index(teacher_root)
    if not recs:
        raise DmVoError(f"{teacher_root}: the index holds no pairs; rebuild with a lower --min-inliers")
    hw = (size[1], size[0])
    src = TeacherPairs(recs, resolve_photos_root(idx, recs, [str(photos)]), hw, seed, augment=False)
    c = token_centers_np((hw[0] // 8, hw[1] // 8))
    fr01, fr10 = [], []
    corr, corr_shuffled = [], []
    for k in range(n_stats):
        s = src.sample(k)
        fr01.append(float(s["valid01"].float().mean()))
        fr10.append(float(s["valid10"].float().mean()))
        v = s["valid01"].numpy()
        if v.sum() >= 20:  # image A at valid tokens against image B at their warp (slightly blurred)
            a = cv2.GaussianBlur(s["image0"][0].numpy(), (0, 0), 1.5)
            b = cv2.GaussianBlur(s["image1"][0].numpy(), (0, 0), 1.5)
            pa, pb = c[v].astype(np.float32), s["w01"].numpy()[v].astype(np.float32)
            ia = cv2.remap(a, pa[:, :1], pa[:, 1:], cv2.INTER_LINEAR).ravel()
            ib = cv2.remap(b, pb[:, :1], pb[:, 1:], cv2.INTER_LINEAR).ravel()
            corr.append(float(np.corrcoef(ia, ib)[0, 1]))
            corr_shuffled.append(float(np.corrcoef(ia, np.roll(ib, len(ib) // 2))[0, 1]))
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for k in range(n_viz):
        s = src.sample(1000 + k)
        a = (s["image0"][0].numpy() * 255).astype(np.uint8)
        b = (s["image1"][0].numpy() * 255).astype(np.uint8)
        canvas = cv2.cvtColor(np.concatenate([a, b], 1), cv2.COLOR_GRAY2BGR)
        canvas = cv2.resize(canvas, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
        v = np.flatnonzero(s["valid01"].numpy())
        pick = rng.choice(v, size=min(n_lines, len(v)), replace=False) if len(v) else v
        w01 = s["w01"].numpy()
        for j, i in enumerate(pick):
            col = tuple(int(x) for x in cv2.applyColorMap(np.uint8([[j * 255 // max(1, len(pick))]]), cv2.COLORMAP_HSV)[0, 0])
            pa = (2 * c[i] + 0.5).astype(int)
            pb = (2 * (w01[i] + np.array([hw[1], 0])) + 0.5).astype(int)
            cv2.circle(canvas, tuple(int(x) for x in pa), 6, col, 2, cv2.LINE_AA)
            cv2.circle(canvas, tuple(int(x) for x in pb), 6, col, 2, cv2.LINE_AA)
            cv2.line(canvas, tuple(int(x) for x in pa), tuple(int(x) for x in pb), col, 1, cv2.LINE_AA)
            for q in (pa, pb):
                cv2.putText(canvas, str(j), (int(q[0]) + 7, int(q[1]) - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.5, col, 1,
                            cv2.LINE_AA)
        cv2.putText(canvas, f"sample {1000 + k}: {float(s['valid01'].float().mean()):.0%} of A tokens valid",
                    (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 255, 255), 1, cv2.LINE_AA)
        p = out / f"sample_{1000 + k}.png"
        with atomic_path(p) as tmp:
            ok, buf = cv2.imencode(".png", canvas)
            tmp.write_bytes(buf.tobytes())
        written.append(str(p))
    stats = {"samples": n_stats, "valid01_mean": float(np.mean(fr01)), "valid01_median": float(np.median(fr01)),
             "valid10_mean": float(np.mean(fr10)), "valid01_p10": float(np.percentile(fr01, 10)),
             "valid01_p90": float(np.percentile(fr01, 90)),
             "intensity_corr_median": float(np.median(corr)) if corr else float("nan"),
             "intensity_corr_shuffled_median": float(np.median(corr_shuffled)) if corr else float("nan"),
             "pictures": written}
    with atomic_path(out / "stats.json") as tmp:
        tmp.write_text(json.dumps(stats, indent=1))
    return stats
