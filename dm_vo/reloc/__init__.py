"""Relocalization and loop closure: global descriptor, keyframe retrieval, 2D-3D pose verification.

- ``descriptor``: ``global_descriptor(image)`` and ``DESCRIPTOR_KIND`` (stored per keyframe in map.db)
- ``retrieval``: rank keyframes by descriptor similarity
- ``localizer``: verify retrieved keyframes by matching + PnP RANSAC, ``Localizer.localize(image, K)``
- ``loop_closure``: ``LoopDetector.propose(...)`` for the VO frontend
- ``mapping``: ``build_map`` (map.db from a posed sequence, triangulating monocular keyframes)
- ``sevenscenes``: reader for the 7-Scenes layout (depth registered to colour)

Only the descriptor is imported eagerly (it is cheap and used by the VO loop for every keyframe).
"""

from dm_vo.reloc.descriptor import DESCRIPTOR_DIM, DESCRIPTOR_KIND, global_descriptor

__all__ = ["DESCRIPTOR_DIM", "DESCRIPTOR_KIND", "global_descriptor"]
