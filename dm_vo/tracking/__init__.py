"""Keyframe tracking (the VO frontend), one concept per module; import from the modules themselves:

- ``frontend``: ``Frontend`` (the state machine: ``process`` / ``finish``), ``drive``
- ``config``: ``FrontendConfig``;  ``results``: ``FrameResult``, ``KeyframeEvent``, ``VOTrajectory``,
  ``FrontendReport``, ``FrameObserver``;  ``timing``: ``Timings``
- ``gate``: blank / blurred images, unusable depth;  ``relative_pose``: frame against keyframe
- ``keyframe_policy``: when a frame becomes a keyframe;  ``keyframes``: keyframe memory (cache, info, LRU)
- ``keyframe_store``: ``MemoryKeyframeStore``, ``MapKeyframeStore`` (map.db);  ``segments``: union-find
- ``relocalization``: retrieval + verification;  ``reuse``: revisited keyframes
- ``graph_builder``: factors of the pose graph, loop detector;  ``local_ba_hook``: local bundle adjustment
- ``mono_init``: monocular two-view initialisation;  ``structure``: triangulated points of keyframes without depth
- ``keyframe_adder``: a tracked frame made a keyframe (structure, graph, BA);  ``segment_start``: a segment's first
  keyframe(s), from depth or the monocular initialisation
"""
