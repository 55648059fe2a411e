"""Tracking over time: fixed-lag smoothing of ``world_from_object`` with a motion model.

``Tracker.update(t, views)`` takes one frame (several calibrated cameras, several objects) and returns
``{instance name: FusedEstimate}`` with ``t`` set, one per live track, every frame, gaps included.

Per track, one ``gtsam.IncrementalFixedLagSmoother`` (iSAM2 with marginalisation of states older than
``lag_s``) holds the states of the last ``lag_s`` seconds, so the per-frame cost stays flat. Per frame:

- **evidence**: the KOS likelihood of the frame's detections of that instance (one vectorised
  ``CustomFactor``, :mod:`fusion.factors`), or their Gaussian pose priors;
- **motion**: ``"random_walk"``: a native ``BetweenFactorPose3`` with covariance ``diag(q_rot^2, q_m^2)
  dt``; ``"constant_velocity"``: a 6-vector body-frame velocity per state and the white-noise-
  acceleration factor of :func:`fusion.factors.constant_velocity_factor` (analytic Jacobians);
- a frame without detections of the instance adds the state with the motion factor only: the estimate
  is the prediction and its covariance grows.

Initialisation, lock-on and recovery:

- a new instance (or one lost: unseen for longer than ``reinit_after_s``) starts from the frame's
  multi-hypothesis MAP (:func:`fusion.multiview.solve_pose`) with a weak prior; a lost track coasts
  outside the smoother until then (its covariance grown in closed form, the rotation's capped) and is
  matched, after the live tracks, to the nearest detection of its object that they leave;
- when the frame's evidence at the prediction is poor (its robust excess NLL above
  ``switch_trigger_nats`` per detection), the frame's own MAP is computed; if moving the whole window
  by the same object-frame correction explains the window's evidence better by ``switch_margin_nats``
  (a hidden handle that comes into view: the past arcs allow the new yaw, the new view demands it), the
  smoother is rebuilt from the corrected window: the tracker locks on;
- a correction that the past evidence refuses is a gross outlier for one frame (the robust
  kernel down-weights it); ``reinit_after_frames`` such frames in a row restart the track.
"""

from __future__ import annotations

import logging
import math
import numbers
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np
from scipy.optimize import linear_sum_assignment

from fusion.association import CHI2_3DOF_999, instance_names
from fusion.factors import constant_velocity_factor, random_walk_factor, velocity_prior, weak_pose_prior
from fusion.lie import exp_se3_batch, rot_z_batch
from fusion.multiview import (
    LIKELIHOODS,
    FusionConfig,
    build_problem,
    cluster_detections,
    floor_covariance,
    solve_pose,
    widen_yaw,
)
from fusion.problem import Problem
from kosnet.errors import KosnetError, check_int, check_real, field_error
from kosnet.geometry.se3 import log_se3
from kosnet.objects import ObjectModel
from kosnet.schema import YAW_BINS, FusedEstimate, ViewFit, parse_views

__all__ = ["Tracker", "TrackerConfig", "MOTION_MODELS"]

MOTION_MODELS = ("random_walk", "constant_velocity")
_log = logging.getLogger(__name__)
CHI2_6DOF_999 = 22.458


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of :class:`Tracker` (units in the names; noise densities per sqrt(second)).

    Attributes:
        random_walk_rot_rad, random_walk_m: random-walk noise densities (rad / sqrt(s), m / sqrt(s)):
            over dt the pose moves by N(0, q^2 dt) per tangent component.
        accel_rot_rad, accel_m: constant-velocity acceleration densities (rad / s^1.5, m / s^1.5).
        initial_velocity_rot_rad, initial_velocity_m: prior spread of a new track's velocity (per s).
        reinit_after_s: a track unseen for longer restarts from its next detection.
        drop_after_s: a track unseen for longer is deleted (None: never).
        min_motion_noise_dt_s: the constant-velocity factor's noise is that of a step at least this
            long, seconds (the prediction keeps the real step; :func:`fusion.factors.
            constant_velocity_factor`): at 1 kHz frames iSAM2 found the system indeterminate without
            it. Frames further apart than this (30 Hz: 33 ms) are unchanged.
        relinearize_threshold: iSAM2's relinearisation threshold for poses (rad, m). PITFALLS
            suggests 0.003 - 0.01; 0.02 gave the same median errors here (1.83 deg / 1.43 mm over 300
            frames, two cameras, constant velocity) at about 20% less time per update
            (docs/tracking.md).
        relinearize_velocity_threshold: the same for velocities (rad/s, m/s): they move more per frame,
            and relinearising every constant-velocity factor at each update costs milliseconds.
        relinearize_skip: iSAM2 looks for variables to relinearise every this many updates (GTSAM's
            default is 10). 3 took the constant-velocity update from 6.8 to 5.7 ms (five trackers in
            lockstep) with the same median errors as 1 (``python -m benchmarks.bench_fusion --only
            relinearize``; docs/tracking.md).
        switch_trigger_nats: excess robust NLL per detection at the prediction above which the frame's
            own multi-hypothesis MAP is computed.
        switch_margin_nats: how much better the corrected window must explain its evidence.
        reinit_after_frames: consecutive frames that refuse the track, and agree with each other
            (a persistent change: the object was moved), before it restarts.
        association_gate: Mahalanobis-squared gate between a detection cluster and a track's
            predicted centre.
        yaw_window_frames: evidence frames used for a wide yaw posterior.
        yaw_gaussian_below_rad: where the frame's own yaw evidence is narrower than this, the yaw
            posterior is the wrapped normal of the smoother's covariance (cheap); otherwise the
            window's evidence.
        fusion: the per-frame fusion settings (likelihood calibration, outlier model, hypotheses).
    """

    random_walk_rot_rad: float = 0.2
    random_walk_m: float = 0.02
    accel_rot_rad: float = 1.0
    accel_m: float = 0.1
    initial_velocity_rot_rad: float = 1.0
    initial_velocity_m: float = 0.3
    reinit_after_s: float = 1.0
    drop_after_s: float | None = None
    min_motion_noise_dt_s: float = 0.005
    relinearize_threshold: float = 0.02
    relinearize_velocity_threshold: float = 0.3
    relinearize_skip: int = 3
    switch_trigger_nats: float = 12.0
    switch_margin_nats: float = 6.0
    reinit_after_frames: int = 3
    association_gate: float = CHI2_3DOF_999
    yaw_window_frames: int = 10
    yaw_gaussian_below_rad: float = math.radians(12.0)
    fusion: FusionConfig = field(default_factory=FusionConfig)

    def __post_init__(self) -> None:
        for name in (
            "random_walk_rot_rad",
            "random_walk_m",
            "accel_rot_rad",
            "accel_m",
            "reinit_after_s",
            "initial_velocity_rot_rad",  # velocity prior sigmas
            "initial_velocity_m",
            "relinearize_threshold",
            "relinearize_velocity_threshold",
            "association_gate",
            "yaw_gaussian_below_rad",
        ):
            check_real(KosnetError, f"tracker.{name}", getattr(self, name), above=0.0)
        for name in ("switch_trigger_nats", "switch_margin_nats", "min_motion_noise_dt_s"):
            check_real(KosnetError, f"tracker.{name}", getattr(self, name), at_least=0.0)
        if self.drop_after_s is not None:
            check_real(KosnetError, "tracker.drop_after_s", self.drop_after_s, above=0.0)
        for name in ("relinearize_skip", "reinit_after_frames", "yaw_window_frames"):
            check_int(KosnetError, f"tracker.{name}", getattr(self, name), at_least=1)
        if not isinstance(self.fusion, FusionConfig):
            raise field_error(KosnetError, "tracker.fusion", "a FusionConfig", self.fusion)


@dataclass
class _Frame:
    """One state of a track inside the window."""

    k: int
    t: float
    problem: Problem | None


def _close(a: np.ndarray, b: np.ndarray, obj: ObjectModel) -> bool:
    """Two poses of the same object within 15 deg and half a bounding radius (frame to frame)."""
    c = np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return (
        math.acos(c) < math.radians(15.0)
        and float(np.linalg.norm(a[:3, 3] - b[:3, 3])) < 0.5 * obj.bounding_radius
    )


def _cap_rotation(cov: np.ndarray) -> np.ndarray:
    """``cov`` (6, 6; rotation first) with the rotation block's variances capped at pi^2 / 3, that of
    a uniform angle in (-pi, pi]: beyond it a Gaussian on the tangent space says nothing more. The
    rotation rows are scaled by S = V diag(sqrt(capped / l)) V^T (the block's eigenvectors V and
    eigenvalues l), which keeps the matrix positive semi-definite and its translation block as is."""
    cap = math.pi**2 / 3.0
    lam, vec = np.linalg.eigh(0.5 * (cov[:3, :3] + cov[:3, :3].T))
    if lam.max() <= cap:
        return cov
    scale = np.sqrt(np.minimum(lam, cap) / np.maximum(lam, 1e-300))
    S = np.eye(6)
    S[:3, :3] = (vec * scale) @ vec.T
    out = S @ cov @ S.T
    return 0.5 * (out + out.T)


def _x(k: int) -> int:
    return gtsam.symbol("x", k)


def _v(k: int) -> int:
    return gtsam.symbol("v", k)


class _Track:
    """One instance's fixed-lag smoother and its window of evidence."""

    def __init__(
        self, name: str, cls: str, obj: ObjectModel, motion: str, lag_s: float, cfg: TrackerConfig
    ) -> None:
        self.name, self.cls, self.obj, self.motion, self.lag_s, self.cfg = name, cls, obj, motion, lag_s, cfg
        self.smoother: gtsam.IncrementalFixedLagSmoother | None = None
        self.window: deque[_Frame] = deque()
        self.k = -1
        self.t_last = -math.inf
        self.t_detected = -math.inf
        self.X = np.eye(4)
        self.V = np.zeros(6)
        self.cov = np.eye(6)
        self.inconsistent = 0
        self.updates = 0
        self.switches = 0
        self.restarts = 0
        self.smoother_failures = 0
        self.broad = False
        self.refused: np.ndarray | None = None
        # While lost, the track coasts from this anchor (state, covariances, time) outside the smoother.
        self.anchor: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float] | None = None

    # ---- smoother plumbing ---------------------------------------------------------------------

    def _new_smoother(self) -> gtsam.IncrementalFixedLagSmoother:
        params = gtsam.ISAM2Params()
        thresholds = gtsam.ISAM2ThresholdMap()
        thresholds.insert(("x", np.full(6, self.cfg.relinearize_threshold)))
        thresholds.insert(("v", np.full(6, self.cfg.relinearize_velocity_threshold)))
        params.setRelinearizeThreshold(thresholds)
        params.relinearizeSkip = self.cfg.relinearize_skip
        params.findUnusedFactorSlots = True
        return gtsam.IncrementalFixedLagSmoother(self.lag_s, params)

    def _update(
        self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, stamps: dict[int, float]
    ) -> None:
        ts = gtsam.FixedLagSmootherKeyTimestampMap()
        for key, t in stamps.items():
            ts.insert((key, t))
        self.smoother.update(graph, values, ts)  # type: ignore[union-attr]
        self.updates += 1

    def _read(self, k: int) -> None:
        est = self.smoother.calculateEstimate()  # type: ignore[union-attr]
        self.X = est.atPose3(_x(k)).matrix()
        if self.motion == "constant_velocity":
            self.V = np.asarray(est.atVector(_v(k)))
        try:
            cov = np.asarray(self.smoother.marginalCovariance(_x(k)))  # type: ignore[union-attr]
        except RuntimeError:  # pragma: no cover - the weak prior keeps the system determinate
            cov = self.cov
        self.cov = floor_covariance(0.5 * (cov + cov.T))

    def _evidence(
        self, graph: gtsam.NonlinearFactorGraph, k: int, problem: Problem | None, X: np.ndarray
    ) -> None:
        if problem is not None:
            for f in problem.factors(_x(k), X):
                graph.add(f)

    def _motion(self, graph: gtsam.NonlinearFactorGraph, k0: int, k1: int, dt: float) -> None:
        c = self.cfg
        if self.motion == "random_walk":
            graph.add(random_walk_factor(_x(k0), _x(k1), dt, c.random_walk_rot_rad, c.random_walk_m))
        else:
            graph.add(
                constant_velocity_factor(
                    _x(k0),
                    _v(k0),
                    _x(k1),
                    _v(k1),
                    dt,
                    c.accel_rot_rad,
                    c.accel_m,
                    min_noise_dt_s=c.min_motion_noise_dt_s,
                )
            )

    def _prior(self, graph: gtsam.NonlinearFactorGraph, k: int, X: np.ndarray) -> None:
        f = self.cfg.fusion
        graph.add(weak_pose_prior(_x(k), X, f.weak_prior_rot_rad, f.weak_prior_m))
        if self.motion == "constant_velocity":
            c = self.cfg
            sig = np.array([c.initial_velocity_rot_rad] * 3 + [c.initial_velocity_m] * 3)
            graph.add(velocity_prior(_v(k), np.zeros(6), sig))

    def _insert(
        self, values: gtsam.Values, stamps: dict[int, float], k: int, t: float, X: np.ndarray, V: np.ndarray
    ) -> None:
        values.insert(_x(k), gtsam.Pose3(X))
        stamps[_x(k)] = t
        if self.motion == "constant_velocity":
            values.insert(_v(k), np.asarray(V, dtype=np.float64))
            stamps[_v(k)] = t

    # ---- life cycle ----------------------------------------------------------------------------

    def start(self, t: float, problem: Problem, X0: np.ndarray) -> None:
        """A fresh smoother whose first state is X0 with this frame's evidence (and a weak prior)."""
        self.smoother = self._new_smoother()
        self.window.clear()
        self.k += 1
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        self._prior(graph, self.k, X0)
        self._evidence(graph, self.k, problem, X0)
        self._insert(values, stamps, self.k, t, X0, np.zeros(6))
        self._update(graph, values, stamps)
        self.window.append(_Frame(self.k, t, problem))
        self.t_last = self.t_detected = t
        self.inconsistent, self.refused = 0, None
        self.anchor = None
        self.restarts += 1
        self._read(self.k)

    def lost(self, t: float) -> bool:
        """Whether the track is lost at time t: unseen for longer than ``reinit_after_s`` (or its
        smoother gave out while predicting). A lost track coasts, and restarts from its next detection."""
        return self.anchor is not None or t - self.t_detected > self.cfg.reinit_after_s

    def _coast(self, t: float) -> None:
        """Predict to time t without the smoother: the motion model's mean from the anchor (the last
        smoothed state) and its covariance grown in closed form, the rotation's capped at that of a
        uniform angle. The smoother is left as it was; nothing it would add could be used, since the
        next detection restarts the track, and a long enough prediction makes iSAM2's system
        indeterminate (GTSAM raises)."""
        if self.anchor is None:
            cov_v = np.zeros((6, 6))
            if self.motion == "constant_velocity":
                try:
                    cov_v = np.asarray(self.smoother.marginalCovariance(_v(self.k)))  # type: ignore[union-attr]
                except (RuntimeError, IndexError):  # a smoother that gave out: the velocity prior's
                    c = self.cfg
                    cov_v = np.diag([c.initial_velocity_rot_rad**2] * 3 + [c.initial_velocity_m**2] * 3)
            self.anchor = (self.X.copy(), self.V.copy(), self.cov.copy(), cov_v, self.t_last)
        X0, V0, cov0, cov_v, t0 = self.anchor
        T = t - t0
        c = self.cfg
        if self.motion == "constant_velocity":
            self.X = X0 @ exp_se3_batch(T * V0)
            q = np.array([c.accel_rot_rad**2] * 3 + [c.accel_m**2] * 3) * T**3 / 3.0
            cov = cov0 + T**2 * (0.5 * (cov_v + cov_v.T)) + np.diag(q)
        else:
            self.X = X0
            cov = cov0 + np.diag([c.random_walk_rot_rad**2] * 3 + [c.random_walk_m**2] * 3) * T
        self.cov = floor_covariance(_cap_rotation(cov))
        self.t_last = t

    def _rebuild(self, correction: np.ndarray, current: np.ndarray, current_v: np.ndarray) -> None:
        """Restart the smoother from the window: past states X_j <- X_j D, the newest state ``current``.

        The newest window frame is not in the smoother yet; the information marginalised before the
        window is dropped (the window's own evidence re-enters with the corrected linearisation).
        """
        est = self.smoother.calculateEstimate()  # type: ignore[union-attr]
        frames = [f for f in list(self.window)[:-1] if est.exists(_x(f.k))] + [self.window[-1]]
        last = frames[-1].k
        poses = {f.k: est.atPose3(_x(f.k)).matrix() @ correction for f in frames[:-1]}
        poses[last] = current
        vel = {last: np.asarray(current_v, dtype=np.float64)}
        if self.motion == "constant_velocity":
            Ad = gtsam.Pose3(np.linalg.inv(correction)).AdjointMap()
            vel.update({f.k: Ad @ np.asarray(est.atVector(_v(f.k))) for f in frames[:-1]})
        self.smoother = self._new_smoother()
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        self._prior(graph, frames[0].k, poses[frames[0].k])
        for i, f in enumerate(frames):
            self._insert(values, stamps, f.k, f.t, poses[f.k], vel.get(f.k, np.zeros(6)))
            self._evidence(graph, f.k, f.problem, poses[f.k])
            if i:
                self._motion(graph, frames[i - 1].k, f.k, f.t - frames[i - 1].t)
        self._update(graph, values, stamps)
        # A second iSAM2 pass settles the freshly linearised window.
        self._update(gtsam.NonlinearFactorGraph(), gtsam.Values(), {})
        self._read(last)

    def _predict(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        if self.motion == "constant_velocity":
            return self.X @ exp_se3_batch(dt * self.V), self.V
        return self.X, self.V

    def _plausible(self, correction: np.ndarray, dt: float) -> bool:
        """Whether X_pred D is within the prediction's 99.9% region (chi-square, 6 dof)."""
        c = self.cfg
        if self.motion == "random_walk":
            q = np.array([c.random_walk_rot_rad**2] * 3 + [c.random_walk_m**2] * 3) * dt
        else:
            q = np.array([c.accel_rot_rad**2] * 3 + [c.accel_m**2] * 3) * dt**3 / 3.0
            q += np.array([c.initial_velocity_rot_rad**2] * 3 + [c.initial_velocity_m**2] * 3) * dt**2
        xi = log_se3(correction)
        return float(xi @ np.linalg.solve(self.cov + np.diag(q), xi)) < CHI2_6DOF_999

    def _window_gain(self, correction: np.ndarray) -> float:
        """sum over the window of NLL(X_j) - NLL(X_j D): how much better the corrected window fits."""
        est = self.smoother.calculateEstimate()  # type: ignore[union-attr]
        gain = 0.0
        for f in self.window:
            if f.problem is None or not est.exists(_x(f.k)):
                continue
            X = est.atPose3(_x(f.k)).matrix()
            nll = f.problem.nll(np.stack([X, X @ correction]))
            gain += float(nll[0] - nll[1])
        return gain

    def step(self, t: float, problem: Problem | None, position: np.ndarray | None) -> int:
        """Advance to time t with this frame's evidence (None: a prediction). Returns LM runs used."""
        if problem is None and self.lost(t):
            self._coast(t)
            return 0
        dt = t - self.t_last
        X_pred, V_pred = self._predict(dt)
        runs = 0
        if problem is not None:
            s_pred = float(problem.nll(X_pred[None])[0])
            if s_pred > self.cfg.switch_trigger_nats * problem.count:
                sol = solve_pose(problem, position, self.cfg.fusion)
                runs = sol.runs
                consistent = True
                if s_pred - sol.nll > self.cfg.switch_margin_nats:
                    D = np.linalg.inv(X_pred) @ sol.world_from_object
                    gain = (s_pred - sol.nll) + self._window_gain(D)
                    if gain > self.cfg.switch_margin_nats:
                        # Lock on: the whole window moves to the frame's hypothesis.
                        self.k += 1
                        self.window.append(_Frame(self.k, t, problem))
                        self._trim(t)
                        self._rebuild(D, sol.world_from_object, V_pred)
                        self.inconsistent = 0
                        self.t_last = self.t_detected = t
                        self.switches += 1
                        return runs
                    if self._plausible(D, dt):
                        X_pred = sol.world_from_object  # a better linearisation point (after a gap)
                    else:
                        consistent = False  # refused by the past and by the motion model: an outlier
                if consistent:
                    self.inconsistent, self.refused = 0, None
                else:
                    # Count only refused frames that agree with each other: a persistent change (the
                    # object was moved), not a series of unrelated outliers.
                    agree = self.refused is not None and _close(self.refused, sol.world_from_object, self.obj)
                    self.inconsistent = self.inconsistent + 1 if agree else 1
                    self.refused = sol.world_from_object
                    if self.inconsistent >= self.cfg.reinit_after_frames:
                        self.start(t, problem, sol.world_from_object)
                        return runs
            else:
                self.inconsistent, self.refused = 0, None
        try:
            self._append(t, problem, X_pred, V_pred, dt)
        except RuntimeError:
            # iSAM2 could not solve the grown system (an indeterminate linear system, after a long
            # prediction): without evidence the track is lost and coasts; with it, it restarts here.
            if problem is None:
                self._coast(t)
                return runs
            if not self.smoother_failures:
                _log.warning(
                    "track %s: iSAM2 found the system indeterminate at t=%.6f s; the track restarts "
                    "from this frame (short frame steps with small accel densities: raise "
                    "tracker.accel_* or tracker.min_motion_noise_dt_s)",
                    self.name,
                    t,
                )
            self.smoother_failures += 1
            sol = solve_pose(problem, position, self.cfg.fusion)
            self.start(t, problem, sol.world_from_object)
            return runs + sol.runs
        self.t_last = t
        if problem is not None:
            self.t_detected = t
        return runs

    def _append(
        self, t: float, problem: Problem | None, X_init: np.ndarray, V_init: np.ndarray, dt: float
    ) -> None:
        k0, k1 = self.k, self.k + 1
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        self._motion(graph, k0, k1, dt)
        self._evidence(graph, k1, problem, X_init)
        self._insert(values, stamps, k1, t, X_init, V_init)
        self._update(graph, values, stamps)  # raises before the track changes
        self.k = k1
        self.window.append(_Frame(self.k, t, problem))
        self._trim(t)
        self._read(self.k)

    def _trim(self, t: float) -> None:
        # The smoother keeps states within lag_s of the newest; the window mirrors it.
        while self.window and self.window[0].t < t - self.lag_s:
            self.window.popleft()

    # ---- reporting -----------------------------------------------------------------------------

    def yaw_posterior(self, problem: Problem | None) -> np.ndarray:
        """(72,) yaw posterior of the current state.

        The smoother's covariance is local: inside a flat arc (a hidden handle) it only sees the arc's
        edges. So the current frame's evidence is profiled over the 72 yaws first; where it is wide
        (second moment above ``yaw_gaussian_below_rad``^2), the posterior is the window's evidence
        (up to ``yaw_window_frames`` frames, each at its own smoothed pose); otherwise the wrapped
        normal of the smoother's yaw variance. A frame without evidence keeps the last choice.
        """
        psi = 2.0 * math.pi * np.arange(YAW_BINS) / YAW_BINS
        Rz = rot_z_batch(psi)
        if problem is not None:
            logp = -problem.nll(self.X[None] @ Rz)
            p = np.exp(logp - logp.max())
            p /= p.sum()
            wrapped = (psi - psi[int(np.argmax(p))] + math.pi) % (2.0 * math.pi) - math.pi
            self.broad = float(p @ wrapped**2) > self.cfg.yaw_gaussian_below_rad**2
        if self.broad and self.anchor is None and any(f.problem is not None for f in self.window):
            est = self.smoother.calculateEstimate()  # type: ignore[union-attr]
            logp = np.zeros(YAW_BINS)
            used = 0
            for f in reversed(self.window):
                if f.problem is None or not est.exists(_x(f.k)):
                    continue
                logp -= f.problem.nll(est.atPose3(_x(f.k)).matrix()[None] @ Rz)
                used += 1
                if used >= self.cfg.yaw_window_frames:
                    break
        else:
            var = float(self.cov[2, 2])
            wrapped = (psi + math.pi) % (2.0 * math.pi) - math.pi
            logp = np.logaddexp.reduce(
                [-0.5 * (wrapped + 2.0 * math.pi * j) ** 2 / var for j in range(-3, 4)], axis=0
            )
        p = np.exp(logp - logp.max())
        return p / p.sum()

    def estimate(
        self,
        t: float,
        problem: Problem | None,
        view_indices: Sequence[int],
        n_views: int,
        t0: float,
        updates: int,
    ) -> FusedEstimate:
        yaw = self.yaw_posterior(problem)
        cov = floor_covariance(widen_yaw(self.cov, yaw))
        fits = [ViewFit(0.0, False) for _ in range(n_views)]
        if problem is not None:
            nll, inl = problem.fit(self.X)
            for m, v in enumerate(view_indices):
                fits[v] = ViewFit(float(nll[m]), bool(inl[m]))
        return FusedEstimate(
            object=self.name,
            world_from_object=self.X,
            covariance=cov,
            yaw_posterior=yaw,
            views=fits,
            iterations=updates,
            time_s=time.perf_counter() - t0,
            t=t,
        )

    def size(self) -> tuple[int, int]:
        """(variables, non-empty factors) held by the smoother."""
        if self.smoother is None:
            return 0, 0
        return int(self.smoother.calculateEstimate().size()), int(self.smoother.getFactors().nrFactors())


class Tracker:
    """Track object instances through frames of calibrated views (DESIGN section 9).

    Args:
        objects: object name -> ``ObjectModel`` (built-ins by default).
        motion: ``"random_walk"`` or ``"constant_velocity"``.
        lag_s: smoothing window, seconds: states older than this are marginalised.
        likelihood: ``"histogram"`` (default) or ``"gaussian"``, as in :func:`fusion.fuse`.
        config: noise densities and thresholds (:class:`TrackerConfig`).

    Example:
        >>> import numpy as np
        >>> from fusion.simulate import simulate_sequence
        >>> from kosnet.objects import load_object
        >>> seq = simulate_sequence(load_object("mug"), 10, np.random.default_rng(0), gap_frames=())
        >>> tracker = Tracker(motion="constant_velocity", lag_s=0.5)
        >>> out = [tracker.update(f["t"], f["views"]) for f in seq.frames]
        >>> sorted(out[-1]), out[-1]["mug"].t == seq.frames[-1]["t"]
        (['mug'], True)
    """

    def __init__(
        self,
        objects: Mapping[str, ObjectModel] | None = None,
        motion: str = "random_walk",
        lag_s: float = 1.0,
        *,
        likelihood: str = "histogram",
        config: TrackerConfig | None = None,
    ) -> None:
        if motion not in MOTION_MODELS:
            raise field_error(KosnetError, "motion", '"random_walk" or "constant_velocity"', motion)
        if not (isinstance(lag_s, (int, float)) and math.isfinite(lag_s) and lag_s > 0):
            raise field_error(KosnetError, "lag_s", "a finite number of seconds > 0", lag_s)
        if likelihood not in LIKELIHOODS:
            raise field_error(KosnetError, "likelihood", '"histogram" or "gaussian"', likelihood)
        self.objects = objects
        self.motion = motion
        self.lag_s = float(lag_s)
        self.likelihood = likelihood
        self.config = config or TrackerConfig()
        self.tracks: dict[str, _Track] = {}
        self.t: float | None = None

    def graph_size(self) -> dict[str, int]:
        """Variables and non-empty factors held by all smoothers (bounded by the lag)."""
        sizes = [tr.size() for tr in self.tracks.values()]
        return {
            "variables": sum(s[0] for s in sizes),
            "factors": sum(s[1] for s in sizes),
            "tracks": len(sizes),
        }

    def _clusters(self, parsed: list[Any]) -> dict[str, list[tuple[ObjectModel, Any]]]:
        groups = cluster_detections(parsed, self.objects, self.config.fusion)
        return {name: [(obj, cl) for cl in clusters] for name, (obj, clusters) in groups.items()}

    def _match(self, name: str, clusters: list[Any], t: float) -> dict[int, str]:
        """Cluster index -> existing track name of object ``name`` (the detections' object key).

        Live tracks first: the Hungarian method on gated Mahalanobis distances to their predicted
        centres. Then lost tracks (:meth:`_Track.lost`), which restart from their next detection:
        the clusters left over, nearest first, whatever the distance (the object may have been moved
        while out of sight).
        """
        tracks = [tr for tr in self.tracks.values() if tr.cls == name]
        live = [tr for tr in tracks if not tr.lost(t)]
        lost = [tr for tr in tracks if tr.lost(t)]
        out: dict[int, str] = {}
        if live and clusters:
            cost = np.full((len(clusters), len(live)), 1e9)
            for j, tr in enumerate(live):
                dt = max(t - tr.t_last, 0.0)
                R = tr.X[:3, :3]
                spread_m2 = self.config.random_walk_m**2 * dt + (0.25 * tr.obj.bounding_radius) ** 2
                growth = spread_m2 * np.eye(3)
                S_tr = R @ tr.cov[3:, 3:] @ R.T + growth
                pred = tr.X[:3, 3] + (R @ tr.V[3:] * dt if self.motion == "constant_velocity" else 0.0)
                for i, (_, cl) in enumerate(clusters):
                    diff = cl.position - pred
                    d2 = float(diff @ np.linalg.solve(S_tr + cl.covariance, diff))
                    if d2 < self.config.association_gate:
                        cost[i, j] = d2
            rows, cols = linear_sum_assignment(cost)
            out = {int(r): live[c].name for r, c in zip(rows, cols, strict=True) if cost[r, c] < 1e9}
        free = [i for i in range(len(clusters)) if i not in out]
        if lost and free:
            dist = np.array(
                [[np.linalg.norm(clusters[i][1].position - tr.X[:3, 3]) for tr in lost] for i in free]
            )
            rows, cols = linear_sum_assignment(dist)
            out.update({free[r]: lost[c].name for r, c in zip(rows, cols, strict=True)})
        return out

    def update(self, t: float, views: Any) -> dict[str, FusedEstimate]:
        """Advance to frame time ``t`` (seconds, increasing) with this frame's views.

        The frame is validated whole before any track changes: a frame refused for bad input leaves
        the tracker as it was, and the corrected frame can be given at the same time.

        Args:
            t: the frame time; must be later than the previous frame's.
            views: kos-detections/1 documents or ``View`` objects (possibly none: a prediction).

        Returns:
            One ``FusedEstimate`` (with ``t``) per live track, predictions included.

        Raises:
            KosnetError: a time that does not increase, or malformed views (naming the field).
        """
        t0 = time.perf_counter()
        if isinstance(t, bool) or not isinstance(t, numbers.Real) or not math.isfinite(float(t)):
            raise field_error(KosnetError, "t", "a finite time in seconds", t)
        t = float(t)
        if self.t is not None and not t > self.t:
            raise field_error(KosnetError, "t", f"a time after the previous frame's {self.t!r}", t)
        parsed = parse_views(views)
        groups = self._clusters(parsed)
        # Every cluster's problem is built (and so validated) before any track moves.
        plan: list[tuple[str, ObjectModel, Any, Problem, list[int], str | None]] = []
        for name, clusters in groups.items():
            matched = self._match(name, clusters, t)
            for i, (obj, cl) in enumerate(clusters):
                items = [
                    (
                        parsed[m.view],
                        parsed[m.view].detections[m.index],
                        f"views[{m.view}].detections[{m.index}]",
                    )
                    for m in cl.members
                ]
                problem = build_problem(items, obj, self.likelihood, self.config.fusion)
                plan.append((name, obj, cl, problem, [m.view for m in cl.members], matched.get(i)))
        self.t = t
        evidence: dict[str, tuple[Problem, list[int]]] = {}
        before = {name: tr.updates for name, tr in self.tracks.items()}
        for name, obj, cl, problem, views_idx, track_name in plan:
            if track_name is None:
                track_name = self._new_name(name)
                track = _Track(track_name, name, obj, self.motion, self.lag_s, self.config)
                sol = solve_pose(problem, cl.position, self.config.fusion)
                track.start(t, problem, sol.world_from_object)
                self.tracks[track_name] = track
            else:
                track = self.tracks[track_name]
                if track.lost(t):
                    sol = solve_pose(problem, cl.position, self.config.fusion)
                    track.start(t, problem, sol.world_from_object)
                else:
                    track.step(t, problem, cl.position)
            evidence[track_name] = (problem, views_idx)
        out: dict[str, FusedEstimate] = {}
        for name, track in list(self.tracks.items()):
            if name not in evidence:
                drop = self.config.drop_after_s
                if drop is not None and t - track.t_detected > drop:
                    del self.tracks[name]
                    continue
                track.step(t, None, None)
            problem, views_idx = evidence.get(name, (None, []))
            updates = track.updates - before.get(name, 0)
            out[name] = track.estimate(t, problem, views_idx, len(parsed), t0, updates)
        return out

    def _new_name(self, name: str) -> str:
        taken = set(self.tracks)
        for candidate in instance_names(name, len(taken) + 1):
            if candidate not in taken:
                return candidate
        raise KosnetError(f"{name}: no free instance name")  # pragma: no cover
