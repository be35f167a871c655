"""Relocalization and loop closure: global descriptor, keyframe retrieval, 2D-3D pose verification.

- ``descriptor``: ``global_descriptor(image)`` and ``DESCRIPTOR_KIND`` (stored per keyframe in map.db), ``is_blank``
- ``retrieval``: ``KeyframeIndex`` (one descriptor per keyframe; ``add``, ``query``, ``search``) and
  ``verify_in_order``: the retrieve-and-verify loop of the localizer, the loop detector and the VO frontend
- ``keyframe_geometry``: ``KeyframeGeometry.lift``, a keyframe's matched pixels to 3-D (depth or sparse points)
- ``verify``: ``pnp_gate`` (the shared PnP decision) and the independent checks of a relocalization answer
- ``localizer``: ``Localizer.localize(image, K)`` against a map
- ``loop_closure``: ``RetrievalLoopDetector.propose(...)`` for the VO frontend
- ``mapping``: ``build_map`` (map.db from a posed sequence, triangulating monocular keyframes)

Only the descriptor is imported eagerly (it is cheap and used by the VO loop for every keyframe).
"""

from dm_vo.reloc.descriptor import DESCRIPTOR_DIM, DESCRIPTOR_KIND, global_descriptor

__all__ = ["DESCRIPTOR_DIM", "DESCRIPTOR_KIND", "global_descriptor"]
