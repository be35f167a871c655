"""``dm-vo match IMG0 IMG1 --out matches.png``: match two images with DeepMatcher and draw the matches."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from apps.arg_types import positive_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("match", help="match two images with DeepMatcher and draw the matches coloured by confidence")
    p.add_argument("image0", help="first image (any format OpenCV reads)")
    p.add_argument("image1", help="second image")
    p.add_argument("--out", default="matches.png",
                   help="output drawing (default: matches.png); an earlier dm-vo match PNG there is replaced")
    p.add_argument("--overwrite", action="store_true", help="replace --out even if dm-vo did not write it")
    p.add_argument("--preset", default=None, help="matcher preset or YAML (default: the best shipped model)")
    p.add_argument("--weights", default="default",
                   help="'default' (shipped weights for the preset), a checkpoint .pt, or 'none' (random)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    p.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16", "fp16"])
    p.add_argument("--subpixel", action="store_true",
                   help="refine image 1's match points photometrically at full resolution (better two-view poses "
                        "at small baselines; docs/matcher.md \"Photometric refinement\")")
    p.add_argument("--covisible", action="store_true",
                   help="match again on the crops holding the first pass's confident matches (wide baselines with a "
                        "zoom or a small overlap; docs/matcher.md \"Co-visible re-matching\")")
    p.add_argument("--max-draw", type=positive_int, default=2000, help="draw at most this many (most confident) matches")
    p.set_defaults(func=run)


def _read(path: str):
    import cv2
    import numpy as np

    from dm_vo.errors import DmVoError

    p = Path(path)
    if not p.is_file():
        raise DmVoError(f"{path}: no such image file; check the path")
    data = np.fromfile(str(p), dtype=np.uint8)
    if data.size == 0:
        raise DmVoError(f"{path}: empty file (0 bytes); pass a PNG/JPEG/... image")
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(0)  # our one-line error replaces OpenCV's decoder chatter on stderr
    try:
        img = cv2.imdecode(data, cv2.IMREAD_COLOR)
    except cv2.error:
        img = None
    finally:
        cv2.utils.logging.setLogLevel(level)
    if img is None:
        raise DmVoError(f"{path}: not a readable image; pass a PNG/JPEG/... file")
    return img


def _save(path: str, canvas) -> None:
    """Write the drawing atomically; a PNG carries our tag so the next run may replace it."""
    from dm_vo.atomic import write_bytes_atomic
    from dm_vo.output_guard import tag_png
    from dm_vo.viz.draw_matches import save_image

    if Path(path).suffix.lower() not in ("", ".png"):
        save_image(path, canvas)
        return
    import cv2

    ok, buf = cv2.imencode(".png", canvas)
    if not ok:
        from dm_vo.errors import DmVoError

        raise DmVoError(f"{path}: cannot encode the drawing as PNG")
    write_bytes_atomic(path, tag_png(buf.tobytes(), "match"))


def run(args: argparse.Namespace) -> int:
    from dm_vo.matchers.deepmatcher import DeepMatcherMatcher
    from dm_vo.output_guard import check_output, png_tag
    from dm_vo.viz.draw_matches import draw_matches

    check_output(args.out, "match", inputs=[args.image0, args.image1], overwrite=args.overwrite, single_file=True,
                 is_ours=lambda p: png_tag(p) == "match")
    img0, img1 = _read(args.image0), _read(args.image1)
    matcher = DeepMatcherMatcher(preset=args.preset, weights=args.weights, device=args.device,
                                 precision=args.precision, subpixel=args.subpixel, covisible=args.covisible or None)
    t0 = time.perf_counter()
    m = matcher.match(img0, img1)
    dt = time.perf_counter() - t0
    state = "trained" if matcher.trained else "RANDOM weights"
    extras = "".join(t for on, t in ((args.subpixel, "  + photometric refinement"),
                                     (args.covisible, "  + co-visible re-match")) if on)
    text = f"{len(m)} matches  {matcher.preset} ({state}){extras}"
    _save(args.out, draw_matches(img0, img1, m.kpts0, m.kpts1, m.confidence, args.max_draw, text))
    mean = float(m.confidence.mean()) if len(m) else 0.0
    print(f"{len(m)} matches (mean confidence {mean:.3f}) in {dt:.2f} s, preset {matcher.preset} ({state}), "
          f"{img0.shape[1]}x{img0.shape[0]} vs {img1.shape[1]}x{img1.shape[0]} (network input "
          f"{_size(matcher, img0)} vs {_size(matcher, img1)}){_refined(matcher)} -> {args.out}")
    return 0


def _refined(matcher) -> str:
    """What the photometric refinement did, for the summary line ("" when it is off)."""
    frac = matcher.run_info()["subpixel"]["refined_fraction"]
    return "" if frac is None else f", {100 * frac:.0f} % of the matches refined photometrically"


def _size(matcher, image) -> str:
    """The network input size DeepMatcher used for ``image`` (aspect kept, long side at most the weights' size)."""
    w, h = matcher.input_size(image.shape[1], image.shape[0])
    return f"{w}x{h}"
