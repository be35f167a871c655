"""Keyframe pose graph on GTSAM: ``Pose3`` nodes, robust ``BetweenFactorPose3`` edges, iSAM2 + final batch LM.

Poses are 4x4 camera-to-world matrices. An edge (i, j, T_ij) says pose_j = pose_i @ T_ij, the same
convention as ``dm_vo.types.LoopConstraint``. Odometry edges use a Huber kernel and loop closures a Cauchy
kernel by default, so a wrong loop closure cannot drag the whole trajectory. iSAM2 relinearises lazily, so
each keyframe triggers up to ``isam_extra_updates`` extra ``update()`` calls, skipped once no variable's delta
reaches the relinearisation threshold (they would change nothing); ``optimize()`` finishes with batch Levenberg-Marquardt
over every factor, starting from the iSAM2 estimate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import gtsam
import numpy as np

from dm_vo.config_merge import NON_NEGATIVE, POSITIVE, at_least, one_of
from dm_vo.types import LoopConstraint


@dataclass
class GraphConfig:
    robust: str = "huber"  # odometry kernel: huber | cauchy | none
    robust_k: float = 1.345
    loop_robust: str = "cauchy"
    loop_robust_k: float = 1.0
    isam_extra_updates: int = 2  # extra ISAM2.update() calls per keyframe so relinearisation converges
    relinearize_threshold: float = 0.01
    relinearize_skip: int = 1
    final_batch: bool = True
    batch_max_iters: int = 100
    prior_sigma: float = 1e-6  # anchors the first keyframe (gauge freedom)
    min_sigma_rot: float = 2e-4  # rad: floors so perfect synthetic data does not give singular noise
    min_sigma_trans: float = 2e-4  # map units
    max_sigma_rot: float = 0.2
    max_sigma_trans: float = 1.0
    weak_link_sigma_rot: float = 1.0  # joins a re-initialised segment to the last keyframe (almost no information)
    weak_link_sigma_trans: float = 10.0
    loop_max_chi2: float = 22.46  # loop factor (6-dof, Gaussian) chi2 at the optimum above this: rejected (p=0.999)
    loop_check_rounds: int = 3  # optimise, drop the worst inconsistent loop(s), repeat

    RANGES: ClassVar[dict] = {  # checked by dm_vo.config_merge.merge_config
        "robust": one_of("huber", "cauchy", "none"), "robust_k": POSITIVE,
        "loop_robust": one_of("huber", "cauchy", "none"), "loop_robust_k": POSITIVE,
        "isam_extra_updates": NON_NEGATIVE, "relinearize_threshold": NON_NEGATIVE, "relinearize_skip": at_least(1),
        "batch_max_iters": at_least(1), "prior_sigma": POSITIVE, "min_sigma_rot": POSITIVE,
        "min_sigma_trans": POSITIVE, "max_sigma_rot": POSITIVE, "max_sigma_trans": POSITIVE,
        "weak_link_sigma_rot": POSITIVE, "weak_link_sigma_trans": POSITIVE, "loop_max_chi2": POSITIVE,
        "loop_check_rounds": NON_NEGATIVE,
    }

    def validate(self) -> str | None:
        """The cross-field problem of these settings, or None (run by merge_config)."""
        if self.min_sigma_rot > self.max_sigma_rot or self.min_sigma_trans > self.max_sigma_trans:
            return "min_sigma_rot/min_sigma_trans must not exceed max_sigma_rot/max_sigma_trans"
        return None


def _key(i: int) -> int:
    return gtsam.symbol("x", int(i))


def _robust(kind: str, k: float, base):
    if kind == "none":
        return base
    est = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy}.get(kind)
    if est is None:
        raise ValueError(f"unknown robust kernel '{kind}' (huber, cauchy, none)")
    return gtsam.noiseModel.Robust.Create(est.Create(k), base)


def sigmas_from_inliers(
    num_inliers: int, rms_px: float, focal_px: float, median_depth: float, config: GraphConfig | None = None
) -> tuple[float, float]:
    """Edge noise (rotation rad, translation map units) from the inlier statistics of a relative pose.

    Each inlier constrains the pose to about ``rms_px / focal`` radians, so the rotation sigma falls as
    1/sqrt(inliers); the translation sigma scales that angle by the scene depth.
    """
    cfg = config or GraphConfig()
    n = max(int(num_inliers), 1)
    ang = max(float(rms_px), 0.3) / float(focal_px) / np.sqrt(n)
    s_rot = float(np.clip(2.0 * ang, cfg.min_sigma_rot, cfg.max_sigma_rot))
    s_t = float(np.clip(2.0 * ang * max(float(median_depth), 1e-3), cfg.min_sigma_trans, cfg.max_sigma_trans))
    return s_rot, s_t


class PoseGraph:
    """Incremental keyframe pose graph. Add poses and edges, call ``update()`` per keyframe, ``optimize()`` at the end."""

    def __init__(self, config: GraphConfig | None = None):
        self.config = config or GraphConfig()
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.config.relinearize_threshold)
        params.relinearizeSkip = self.config.relinearize_skip
        params.setFactorization("QR")
        self._isam = gtsam.ISAM2(params)
        self._all = gtsam.NonlinearFactorGraph()  # every factor with its robust kernel
        self._plain = gtsam.NonlinearFactorGraph()  # the same factors with Gaussian noise (loop chi2 check)
        self._odometry_idx: list[int] = []  # prior and odometry factors (never rejected)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._estimate = gtsam.Values()
        self._keys: list[int] = []
        self._key_set: set[int] = set()
        self._has_prior = False
        self._ba: dict[tuple[int, int], tuple] = {}  # local-BA edges: pair -> (robust factor, Gaussian, iSAM2 index)
        self.num_loops = 0
        self.rejected_loops = 0  # loops the final consistency check dropped
        self.isam_updates = 0  # ISAM2.update() calls so far (extra ones are skipped when they would do nothing)

    def __len__(self) -> int:
        """Number of keyframe nodes (without copying ``keys``)."""
        return len(self._keys)

    def __contains__(self, kf_id: int) -> bool:
        return int(kf_id) in self._key_set

    @property
    def keys(self) -> list[int]:
        return list(self._keys)

    def add_pose(self, kf_id: int, initial: np.ndarray) -> None:
        """New keyframe node with an initial guess; the first one is anchored by a tight prior."""
        pose = gtsam.Pose3(np.asarray(initial, np.float64))
        self._new_values.insert(_key(kf_id), pose)
        self._keys.append(int(kf_id))
        self._key_set.add(int(kf_id))
        if not self._has_prior:
            noise = gtsam.noiseModel.Isotropic.Sigma(6, self.config.prior_sigma)
            self._add(gtsam.PriorFactorPose3(_key(kf_id), pose, noise))
            self._has_prior = True

    def _add(self, factor, plain=None, known_inlier: bool = True) -> None:
        self._new_factors.push_back(factor)
        self._all.push_back(factor)
        if known_inlier:
            self._odometry_idx.append(self._plain.size())
        self._plain.push_back(plain if plain is not None else factor)

    def add_between(
        self, i: int, j: int, T_ij: np.ndarray, sigma_rot: float, sigma_trans: float, robust: str | None = None,
        robust_k: float | None = None, loop: bool = False,
    ) -> None:
        """Relative pose edge pose_j = pose_i @ T_ij with diagonal noise (rx, ry, rz, tx, ty, tz) and a robust kernel."""
        base = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_rot] * 3 + [sigma_trans] * 3, np.float64))
        noise = _robust(robust or self.config.robust, robust_k or self.config.robust_k, base)
        meas = gtsam.Pose3(np.asarray(T_ij, np.float64))
        self._add(
            gtsam.BetweenFactorPose3(_key(i), _key(j), meas, noise),
            plain=gtsam.BetweenFactorPose3(_key(i), _key(j), meas, base),
            known_inlier=not loop,
        )

    def add_weak_link(self, i: int, j: int, T_ij: np.ndarray | None = None) -> None:
        """Nearly uninformative edge that keeps a re-initialised segment attached to the graph."""
        self.add_between(
            i, j, np.eye(4) if T_ij is None else T_ij, self.config.weak_link_sigma_rot, self.config.weak_link_sigma_trans,
            robust="none",
        )

    def add_loop(self, lc: LoopConstraint) -> None:
        """Loop-closure / relocalization constraint between two existing keyframes (Cauchy kernel by default)."""
        self.add_between(
            lc.kf_i, lc.kf_j, lc.T_ij, lc.sigma_rot, lc.sigma_trans, self.config.loop_robust, self.config.loop_robust_k, loop=True
        )
        self.num_loops += 1

    def update(self) -> None:
        """Feed pending factors/values to iSAM2, then iterate so relinearisation converges."""
        if self._new_factors.size() == 0 and self._new_values.size() == 0:
            return
        self._isam.update(self._new_factors, self._new_values)
        self.isam_updates += 1
        for _ in range(self.config.isam_extra_updates):
            if not self._would_relinearize():
                break  # an update without new factors would relinearize nothing: the estimate is final
            self._isam.update()
            self.isam_updates += 1
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._estimate = self._isam.calculateEstimate()

    def _would_relinearize(self) -> bool:
        """Whether the next ``ISAM2.update()`` relinearizes a variable: some delta component reaches the threshold
        (checked on every update with ``relinearize_skip`` 1; otherwise assume it may)."""
        if self.config.relinearize_skip != 1:
            return True
        delta = self._isam.getDelta().vector()
        return bool(delta.size) and float(np.abs(delta).max()) >= self.config.relinearize_threshold

    def pose(self, kf_id: int) -> np.ndarray:
        """Current estimate of a keyframe pose (its initial guess if not yet updated)."""
        k = _key(kf_id)
        if self._estimate.exists(k):
            return self._estimate.atPose3(k).matrix()
        return self._new_values.atPose3(k).matrix()

    def poses(self) -> dict[int, np.ndarray]:
        return {i: self.pose(i) for i in self._keys}

    def optimize(self) -> dict[int, np.ndarray]:
        """Final batch optimisation over all factors from the iSAM2 estimate; returns every pose.

        Levenberg-Marquardt with robust (Huber) odometry. With loop closures: solve odometry only, then check the
        loops on a Gaussian graph (robust odometry would let one edge absorb a wrong loop; odometry edges that
        are already inconsistent at the odometry optimum keep Huber). A loop whose chi2 exceeds ``loop_max_chi2``
        is dropped, worst first, at most ``loop_check_rounds`` times (then none is kept). The accepted loops enter
        the final solve as Gaussian factors (a robust kernel gives up a correct loop once drift is many sigmas).
        With no accepted loop the result is exactly the odometry-only one, so a wrong loop cannot bend the
        trajectory. (GNC on the all-Gaussian graph, used before, let one bad odometry edge pull the whole graph
        and then rejected the correct loops.)
        """
        self.update()
        if not (self.config.final_batch and self._keys):
            return self.poses()
        lm = gtsam.LevenbergMarquardtParams()
        lm.setMaxIterations(self.config.batch_max_iters)
        start = self._estimate
        loops = [i for i in range(self._all.size()) if i not in set(self._odometry_idx)]
        odometry = gtsam.NonlinearFactorGraph()
        for i in self._odometry_idx:
            odometry.push_back(self._all.at(i))
        for f, _, _ in self._ba.values():
            odometry.push_back(f)
        # Start from the odometry-only optimum: the iSAM2 estimate may already be bent by a wrong loop.
        odo_est = gtsam.LevenbergMarquardtOptimizer(odometry, start, lm).optimize()
        # Consistency check on a Gaussian graph (with robust odometry one edge would absorb a wrong loop), except
        # for odometry edges already inconsistent with the odometry-only optimum: they keep their robust kernel.
        plain_odometry = gtsam.NonlinearFactorGraph()
        for i in self._odometry_idx:
            bad = 2.0 * self._plain.at(i).error(odo_est) > self.config.loop_max_chi2
            plain_odometry.push_back(self._all.at(i) if bad else self._plain.at(i))
        for f, plain, _ in self._ba.values():
            plain_odometry.push_back(f if 2.0 * plain.error(odo_est) > self.config.loop_max_chi2 else plain)
        self.rejected_loops = 0
        rounds = 0
        while loops:
            graph = gtsam.NonlinearFactorGraph(plain_odometry)
            for i in loops:
                graph.push_back(self._plain.at(i))
            est = gtsam.LevenbergMarquardtOptimizer(graph, odo_est, lm).optimize()
            chi2 = np.array([2.0 * self._plain.at(i).error(est) for i in loops])
            worst = int(np.argmax(chi2))
            if chi2[worst] <= self.config.loop_max_chi2:
                break
            if rounds >= self.config.loop_check_rounds:
                self.rejected_loops += len(loops)  # still inconsistent after every round: keep none
                loops = []
                break
            loops.pop(worst)
            self.rejected_loops += 1
            rounds += 1
        est = odo_est
        if loops:
            # Final: robust odometry (a bad odometry edge stays down-weighted) plus the accepted loops, Gaussian
            # (a robust kernel would give up a correct loop once drift is many sigmas large).
            graph = gtsam.NonlinearFactorGraph(odometry)
            for i in loops:
                graph.push_back(self._plain.at(i))
            est = gtsam.LevenbergMarquardtOptimizer(graph, odo_est, lm).optimize()
        self._estimate = est
        return self.poses()

    def error(self) -> float:
        """Total factor-graph error at the current estimate (for tests and diagnostics)."""
        if not self._keys:
            return 0.0
        return float(self._all.error(self._estimate)) + sum(f.error(self._estimate) for f, _, _ in self._ba.values())

    def set_local_ba_edges(self, edges: list[tuple]) -> None:
        """Local bundle adjustment results as edges (i, j, T_ij, sigma_rot, sigma_trans[, information]): pose_j =
        pose_i @ T_ij, with the odometry kernel; an optional [6,6] information (rotation, translation; e.g. a depth
        ICP's) is added to the sigmas' diagonal one. Each replaces the earlier BA edge of the same pair (a keyframe
        is in several window solves: only the latest counts, not one factor per solve), removed from iSAM2 in the
        same update.
        They count as odometry in the final batch."""
        self.update()  # pending factors first: the BA factors' iSAM2 indices then come from this update alone
        new = gtsam.NonlinearFactorGraph()
        remove: list[int] = []
        added = []
        for i, j, T, s_rot, s_t, *extra in edges:
            key = (int(i), int(j))
            old = self._ba.pop(key, None)
            if old is not None:
                remove.append(old[2])
            sigmas = np.array([s_rot] * 3 + [s_t] * 3, np.float64)
            if extra and extra[0] is not None:
                base = gtsam.noiseModel.Gaussian.Information(np.diag(1.0 / sigmas ** 2) + np.asarray(extra[0]))
            else:
                base = gtsam.noiseModel.Diagonal.Sigmas(sigmas)
            meas = gtsam.Pose3(np.asarray(T, np.float64))
            noise = _robust(self.config.robust, self.config.robust_k, base)
            f = gtsam.BetweenFactorPose3(_key(i), _key(j), meas, noise)
            new.push_back(f)
            added.append((key, f, gtsam.BetweenFactorPose3(_key(i), _key(j), meas, base)))
        if not added and not remove:
            return
        res = self._isam.update(new, gtsam.Values(), remove)
        self.isam_updates += 1
        for (key, f, plain), idx in zip(added, res.getNewFactorsIndices()):
            self._ba[key] = (f, plain, int(idx))
        for _ in range(self.config.isam_extra_updates):
            if not self._would_relinearize():
                break
            self._isam.update()
            self.isam_updates += 1
        self._estimate = self._isam.calculateEstimate()
