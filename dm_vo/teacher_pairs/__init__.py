"""Real multi-view training pairs for DeepMatcher with teacher pseudo-ground-truth (XFeat + LighterGlue, densified
with XFeat mutual-NN and SIFT, verified by a fundamental matrix), in the format ``matcher.train.realmv_data`` reads.

- ``candidates``: which image pairs of a photos root are candidates (``mv_*`` sets, ``stereo_*`` pairs);
- ``teacher``: the teacher matchers and the verification of one pair (``process_pair``);
- ``build``: every candidate through the teacher, written as ``<out>/pairs/NNNNN.npz`` + ``<out>/index.json``;
- ``review``: valid-token statistics and pictures of the training samples a built directory gives.

The command line is ``python -m apps.build_teacher_pairs``. The teacher is ``dm_vo.matchers`` (XFeat, SIFT), which
is why this lives in dm_vo and not in matcher/ (matcher/ knows nothing of dm_vo).
"""
