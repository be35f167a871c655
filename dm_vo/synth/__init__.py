"""Synthetic RGB-D sequences with exact ground truth: scene, renderer, trajectories, camera effects, writers.

``generate_sequence(n, size=(W, H), seed=S, **options)`` returns ``Frame`` objects with image, depth (float32
metres) and ``gt_pose`` (camera-to-world) filled; ``make_sequence`` is the lazy variant with ``.intrinsics``,
``.poses`` and ``.scene``. ``dm_vo.synth.writers.write_sequence`` writes frames in the formats of ``docs/formats.md``.
"""

from dm_vo.synth.generate import SynthConfig, SynthSequence, generate_sequence, make_intrinsics, make_sequence

__all__ = ["SynthConfig", "SynthSequence", "generate_sequence", "make_intrinsics", "make_sequence"]
