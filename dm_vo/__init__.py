"""dm-vo: visual odometry and relocalization built around the DeepMatcher matcher.

Layers: ``dm_vo.geometry``/``dm_vo.graph`` (pure maths, no I/O), ``dm_vo.sources`` (frame readers),
``dm_vo.mapdb`` (SQLite map storage), ``dm_vo.viz`` (plots, rerun), ``dm_vo.eval`` (metrics).
The matcher network itself lives in the separate ``matcher`` package, which knows nothing of VO.
"""

__version__ = "0.1.0"
