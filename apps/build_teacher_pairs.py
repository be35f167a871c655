"""Real multi-view training pairs with teacher pseudo-ground-truth (XFeat + LighterGlue, verified by a fundamental
matrix), for ``matcher.train.realmv_data.TeacherPairs``: the command line over ``dm_vo.teacher_pairs``.

Candidate pairs are every pair of images inside each multi-view set under the photos root (``mv_*``: each directory
that holds images is a set; ``mv_demo_pairs`` pairs by name stem) and every rectified stereo pair (``stereo_*``:
``image_0/X`` with ``image_1/X``). Evaluation sets (``scannet_pairs``, ``tum_*``, ``kapture``) are never read.

Each image is read as grayscale and downscaled so its long side is at most ``--max-side``. A cheap XFeat mutual-
nearest-neighbour match + F check first rejects pairs without overlap (LighterGlue costs seconds per pair on a CPU);
the survivors are matched with LighterGlue (its F, USAC_MAGSAC 1 px / 0.9999, must have ``min_lg_inliers``), densified
with the XFeat MNN matches and SIFT (ratio 0.8) matches that agree with the teacher's F, and kept when the final F
on the union has at least ``--min-inliers`` inliers.

Usage::

    python -m apps.build_teacher_pairs --photos ../shared/data/photos --out work_data/teacher [--max-side 640]

With ``--sfm [SET ...]`` the pairs come from a COLMAP reconstruction of each photo set instead (pycolmap, CPU;
``pip install 'dm-vo[sfm]'``): every two registered views sharing ``--sfm-min-shared`` triangulated points, the
shared tracks as correspondences (``dm_vo.teacher_pairs.sfm``); default output work_data/teacher_sfm::

    OMP_NUM_THREADS=1 python -m apps.build_teacher_pairs --sfm --threads 1 --out work_data/teacher_sfm

Output: ``<out>/pairs/NNNNN.npz`` (points0, points1 in resized pixels, image0/image1 relative to the photos root,
size0/size1 as (W, H), inliers, F, source per point: 0 LighterGlue, 1 XFeat MNN, 2 SIFT) and ``<out>/index.json``; the directory is replaced
atomically.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from apps.user_errors import OneLineArgumentParser  # usage errors on one line

    ap = OneLineArgumentParser(prog="build_teacher_pairs", description=__doc__.split("\n\n")[0])
    ap.add_argument("--photos", default="../shared/data/photos", help="photos root (../shared/data/photos)")
    ap.add_argument("--out", help="output directory (default work_data/teacher, with --sfm work_data/teacher_sfm); "
                    "an earlier result of the same kind there is replaced atomically")
    ap.add_argument("--overwrite", action="store_true", help="replace --out even if this script did not write it")
    ap.add_argument("--max-side", type=int, default=640)
    ap.add_argument("--top-k", type=int, default=4096, help="XFeat keypoints per image")
    ap.add_argument("--lg-top-k", type=int, default=1024, help="strongest keypoints given to LighterGlue")
    ap.add_argument("--min-inliers", type=int, default=150)
    ap.add_argument("--prefilter-min", type=int, default=40, help="XFeat-MNN F inliers needed to run LighterGlue")
    ap.add_argument("--no-sift", action="store_true", help="do not densify with SIFT matches")
    ap.add_argument("--sets", nargs="*", help="only these sets (name or prefix, e.g. stereo_eth3d_twoview)")
    ap.add_argument("--limit", type=int, help="only the first N candidate pairs (smoke tests)")
    ap.add_argument("--device", default="cpu", help="torch device for XFeat/LighterGlue (cpu, cuda)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--sfm", nargs="*", metavar="SET",
                    help="pairs from an SfM reconstruction (pycolmap) of these photo-set folders or set names under "
                         "--photos, instead of the XFeat teacher; no names: every mv_* set")
    ap.add_argument("--sfm-min-shared", type=int, default=50, help="3-D points two views must share to make a pair")
    ap.add_argument("--sfm-max-reproj", type=float, default=1.5,
                    help="keep a track observation reprojecting within this many stored pixels")
    ap.add_argument("--sfm-min-model-images", type=int, default=3,
                    help="ignore COLMAP models of fewer images (a two-image model is unconfirmed two-view matching)")
    ap.add_argument("--sfm-max-image-size", type=int, default=1000, help="long side for COLMAP's SIFT extraction")
    ap.add_argument("--sfm-camera-model", default="SIMPLE_RADIAL",
                    choices=["SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV"])
    ap.add_argument("--sfm-fast", action="store_true",
                    help="plain SIFT and unguided matching: ~3x faster, 25-40%% fewer tracks")
    ap.add_argument("--sfm-mapper-seconds", type=float, default=480.0, help="give up mapping a set after this")
    ap.add_argument("--sfm-reuse", action="store_true",
                    help="reuse the COLMAP models an earlier --sfm build saved in --out: only the pairs are re-derived "
                         "(--sfm-max-image-size/-camera-model/-fast do not apply to reused sets)")
    ap.add_argument("--viz", metavar="DIR", help="also write sample pictures and valid-token statistics to DIR")
    ap.add_argument("--viz-only", action="store_true", help="skip building; only --viz from the existing --out")
    args = ap.parse_args(argv)
    if args.out is None:
        args.out = "work_data/teacher_sfm" if args.sfm is not None else "work_data/teacher"
    from apps.user_errors import report_user_errors

    return report_user_errors("build_teacher_pairs", lambda: _run_sfm(args) if args.sfm is not None else _run(args))


def _print_viz(stats: dict | None, where: str) -> None:
    if stats:
        print(f"valid tokens per sample (A→B): mean {stats['valid01_mean']:.1%}, median {stats['valid01_median']:.1%}, "
              f"p10 {stats['valid01_p10']:.1%}, p90 {stats['valid01_p90']:.1%}; intensity corr A(token)~B(warp) median "
              f"{stats['intensity_corr_median']:.3f} (shuffled {stats['intensity_corr_shuffled_median']:.3f}); "
              f"pictures in {where}")


def _run_sfm(args: argparse.Namespace) -> int:
    from dm_vo.teacher_pairs.sfm import MARKER_COMMAND, SfmConfig, build_sfm

    cfg = SfmConfig(max_image_size=args.sfm_max_image_size, camera_model=args.sfm_camera_model,
                    threads=max(1, args.threads), mapper_seconds=args.sfm_mapper_seconds, max_side=args.max_side,
                    min_shared=args.sfm_min_shared, max_reproj_px=args.sfm_max_reproj,
                    min_model_images=args.sfm_min_model_images, domain_size_pooling=not args.sfm_fast,
                    guided_matching=not args.sfm_fast)
    out = Path(args.out)
    if not args.viz_only:
        from dm_vo.output_guard import check_output

        check_output(out, MARKER_COMMAND, inputs=[args.photos], overwrite=args.overwrite)
        idx = build_sfm(Path(args.photos), out, cfg, args.sfm or None, out if args.sfm_reuse else None)
        print(f"{'set':36s} {'images':>6s} {'reg':>4s} {'pairs':>5s}  rotation 0-10/10-20/20-30/30-45/>45  "
              f"{'median corr':>11s} {'Sampson px':>10s}")
        for name, st in idx["sets"].items():
            b = "/".join(str(v) for v in st["rotation_buckets"].values())
            print(f"{name:36s} {st['images']:6d} {st['registered']:4d} {st['pairs']:5d}  {b:35s} "
                  f"{st['median_correspondences']:11.0f} {st['median_sampson_px']:10.2f}")
        print(f"wrote {idx['kept']} pairs in {idx['seconds']:.0f} s → {out}/index.json")
    if args.viz:
        import torch

        from dm_vo.teacher_pairs.review import report

        torch.set_num_threads(max(1, args.threads))
        _print_viz(report(out, Path(args.photos), Path(args.viz)), args.viz)
    return 0


def _run(args: argparse.Namespace) -> int:
    import torch

    from dm_vo.teacher_pairs.build import build
    from dm_vo.teacher_pairs.review import report
    from dm_vo.teacher_pairs.teacher import BuildConfig

    torch.set_num_threads(max(1, args.threads))
    cfg = BuildConfig(max_side=args.max_side, top_k=args.top_k, lg_top_k=args.lg_top_k,
                      min_inliers=args.min_inliers, prefilter_min=args.prefilter_min, sift=not args.no_sift,
                      device=args.device)
    if not args.viz_only:
        from dm_vo.output_guard import check_output

        check_output(args.out, "build_teacher_pairs", inputs=[args.photos], overwrite=args.overwrite)
    idx = None if args.viz_only else build(Path(args.photos), Path(args.out), cfg, args.sets, args.limit)
    stats = report(Path(args.out), Path(args.photos), Path(args.viz)) if args.viz else None
    _print_viz(stats, args.viz)
    if idx is None:
        return 0
    for name, st in idx["sets"].items():
        print(f"{name:40s} considered {st['considered']:4d}  prefilter-rejected {st['prefilter_rejected']:4d}  "
              f"kept {st['kept']:4d}  median inliers {st['median_inliers']:.0f}")
    print(f"kept {idx['kept']} of {idx['considered']} pairs in {idx['seconds']:.0f} s → {args.out}/index.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
