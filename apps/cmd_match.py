"""``dm-vo match IMG0 IMG1 --out matches.png``: match two images with DeepMatcher and draw the matches."""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("match", help="match two images with DeepMatcher and draw the matches coloured by confidence")
    p.add_argument("image0", help="first image (any format OpenCV reads)")
    p.add_argument("image1", help="second image")
    p.add_argument("--out", default="matches.png", help="output drawing (default: matches.png)")
    p.add_argument("--preset", default=None, help="matcher preset or YAML (default: the best shipped model)")
    p.add_argument("--weights", default="default",
                   help="'default' (shipped weights for the preset), a checkpoint .pt, or 'none' (random)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    p.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16", "fp16"])
    p.add_argument("--max-draw", type=int, default=2000, help="draw at most this many (most confident) matches")
    p.set_defaults(func=run)


def _read(path: str):
    import cv2
    import numpy as np

    from dm_vo.errors import DmVoError

    p = Path(path)
    if not p.is_file():
        raise DmVoError(f"{path}: no such image file; check the path")
    img = cv2.imdecode(np.fromfile(str(p), dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise DmVoError(f"{path}: not a readable image; pass a PNG/JPEG/... file")
    return img


def run(args: argparse.Namespace) -> int:
    from dm_vo.matchers.deepmatcher import DeepMatcherMatcher
    from dm_vo.viz.draw_matches import draw_matches, save_image

    img0, img1 = _read(args.image0), _read(args.image1)
    matcher = DeepMatcherMatcher(preset=args.preset, weights=args.weights, device=args.device,
                                 precision=args.precision)
    t0 = time.perf_counter()
    m = matcher.match(img0, img1)
    dt = time.perf_counter() - t0
    state = "trained" if matcher.trained else "RANDOM weights"
    text = f"{len(m)} matches  {matcher.preset} ({state})"
    save_image(args.out, draw_matches(img0, img1, m.kpts0, m.kpts1, m.confidence, args.max_draw, text))
    mean = float(m.confidence.mean()) if len(m) else 0.0
    print(f"{len(m)} matches (mean confidence {mean:.3f}) in {dt:.2f} s, preset {matcher.preset} ({state}), "
          f"{img0.shape[1]}x{img0.shape[0]} vs {img1.shape[1]}x{img1.shape[0]} -> {args.out}")
    return 0
