"""Evaluation: numbers, never pictures (``dm_vo.viz`` draws them; a plotter is passed in where figures are wanted).

- ``trajectory_metrics``: ATE / RPE with evo semantics;  ``pose_auc``: relative pose from matches and pose AUC
- ``pairs``: the ScanNet-1500 pairs protocol for any Matcher;  ``pair_sets``: TUM and synthetic pair sets
- ``matcher_comparison``: matchers on the pair sets with a paired bootstrap (``bootstrap``) against the baselines
- ``scannet_e2e``: ScanNet end to end, one VO run per scene in a child process (``scene_run``)
"""
