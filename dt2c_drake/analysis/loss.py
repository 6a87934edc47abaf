"""Where and why a run loses the target (``dt2c study``), from ground truth: the plant's
poses {C} and {T} in the run log, never the estimator's.

Plain numpy on a run log (the format of :mod:`dt2c_drake.analysis.metrics`), which here also needs
``p_WT``, ``R_WT`` (the true target frame {T}: the board's centre, z out of the board),
``detection_valid`` (K,) bool (the detector's last frame gave a pose) and, optionally,
``qp_failures`` (K,) (cumulative count).

Geometry per sample: :func:`bearing_deg` (the angle of {T} off the optical axis),
:func:`board_view_angle_deg` (how obliquely the camera sees the board) and
:func:`view_hold_speed` against :func:`camera_speed` (whether the robot could keep up). The
cause of a failure: :func:`classify_failure`, one of :data:`FAILURE_CAUSES` or None for a success.
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.sensors import CameraInfo

from dt2c_drake.analysis.metrics import Log, longest_detection_gap, pose_errors, success_failures
from dt2c_drake.markers import MarkerLayout, marker_layout
from dt2c_drake.params import ExperimentParams, paper_params
from dt2c_drake.perception.camera_model import CameraConfig, camera_info
from dt2c_drake.perception.config import ProjectedCameraConfig
from dt2c_drake.perception.projection import marker_views, target_visibility

# Why the camera does not see the target at an instant (view_cause), in the order tested.
VIEW_CAUSES = ("left_fov", "too_oblique", "too_small_or_far", "undetected_while_visible")
# Why a run fails: a loss of the target (a view cause), else the controller's QP failing, else
# a final error beyond the success criterion.
FAILURE_CAUSES = (*VIEW_CAUSES, "qp_failure", "never_converged")


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The angle [deg] between the vectors a and b (..., 3), in [0, 180]."""
    cos = np.einsum("...i,...i->...", a, b) / (np.linalg.norm(a, axis=-1)
                                               * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def bearing_deg(p_WC: np.ndarray, R_WC: np.ndarray, p_WT: np.ndarray) -> np.ndarray:
    """The bearing of {T} in the image [deg], (K,): the angle between the optical axis z_C
    and the ray from {C} to the origin of {T} (0: {T} at the principal point; over 90: behind
    the camera)."""
    return _angle_deg(np.asarray(R_WC)[..., :, 2], np.asarray(p_WT) - np.asarray(p_WC))


def board_view_angle_deg(p_WC: np.ndarray, p_WT: np.ndarray, R_WT: np.ndarray) -> np.ndarray:
    """The board's viewing angle [deg], (K,): the angle between the board's normal z_T and
    the line of sight from {T} to {C} (0: seen head-on; over 90: seen from behind)."""
    return _angle_deg(np.asarray(R_WT)[..., :, 2], np.asarray(p_WC) - np.asarray(p_WT))


def view_hold_speed(t: np.ndarray, p_WC: np.ndarray, p_WT: np.ndarray, R_WT: np.ndarray
                    ) -> np.ndarray:
    """The speed [m/s], (K,), at which the camera would have to move to keep its position in
    {T} (and so the board's viewing angle and distance): |v_T + omega_T x (p_C - p_T)|, with
    the target's velocity and yaw rate about the vertical by central differences of its
    logged path. Against the camera's own speed it says when the robot cannot keep up."""
    t = np.asarray(t, dtype=float)
    p_WT = np.asarray(p_WT, dtype=float)
    R_WT = np.asarray(R_WT, dtype=float)
    v_T = np.gradient(p_WT, t, axis=0)
    yaw = np.unwrap(np.arctan2(R_WT[:, 1, 0], R_WT[:, 0, 0]))
    omega = np.zeros_like(p_WT)
    omega[:, 2] = np.gradient(yaw, t)
    return np.linalg.norm(v_T + np.cross(omega, np.asarray(p_WC) - p_WT), axis=1)


def camera_speed(t: np.ndarray, p_WC: np.ndarray) -> np.ndarray:
    """The camera's speed [m/s], (K,), by central differences of its logged path."""
    return np.linalg.norm(np.gradient(np.asarray(p_WC, dtype=float),
                                      np.asarray(t, dtype=float), axis=0), axis=1)


def undetected_time_s(t: np.ndarray, detection_valid: np.ndarray) -> float:
    """The time [s] the detector reports no detection, in all: each sample without one counts
    the interval to the next sample (sampled at the log's rate)."""
    t = np.asarray(t, dtype=float)
    return float(np.sum(np.diff(t) * ~np.asarray(detection_valid, dtype=bool)[:-1]))


def true_X_CT(log: Log) -> tuple[np.ndarray, np.ndarray]:
    """The true pose of {T} in {C} per sample: R_CT (K, 3, 3), p_CT (K, 3)."""
    R_WC = np.asarray(log["R_WC"], dtype=float)
    R_CW = np.swapaxes(R_WC, -1, -2)
    R_CT = R_CW @ np.asarray(log["R_WT"], dtype=float)
    p_CT = np.einsum("kij,kj->ki", R_CW, np.asarray(log["p_WT"]) - np.asarray(log["p_WC"]))
    return R_CT, p_CT


def view_cause(R_CT: np.ndarray, p_CT: np.ndarray, info: CameraInfo, layout: MarkerLayout,
               min_side_px: float, max_view_angle_deg: float, far_m: float) -> str:
    """Why the camera does not see the target with {T} truly at (R_CT, p_CT) in {C}: the
    first of the projected camera's rules
    (:func:`dt2c_drake.perception.projection.visible_marker_corners`) that leaves no marker,
    in this order:

    - ``left_fov``: the origin of {T} is not in the image (or is behind the camera), or no
      marker lies entirely inside the image, in front of the camera;
    - ``too_oblique``: every marker inside the image is seen at a viewing angle over
      ``max_view_angle_deg`` (per marker: the angle between the board's normal and the line
      of sight from the marker's centre to {C});
    - ``too_small_or_far``: every one left has its shortest side under ``min_side_px`` or a
      corner beyond the camera's far plane ``far_m``;
    - ``undetected_while_visible``: some marker passes every rule (a detector that misses a
      visible marker: possible with the rendered camera, or an estimate the estimator
      rejects).
    """
    R_CT, p_CT = np.asarray(R_CT, dtype=float), np.asarray(p_CT, dtype=float)
    T_in_image, _ = target_visibility(RigidTransform(RotationMatrix(R_CT), p_CT), info, layout)
    views = marker_views(R_CT, p_CT, info, layout)
    left = views.in_image
    if not T_in_image or not left.any():
        return "left_fov"
    left &= ~(views.view_angle_deg > max_view_angle_deg)
    if not left.any():
        return "too_oblique"
    left &= ~(views.shortest_side_px < min_side_px) & ~(views.farthest_m > far_m)
    if not left.any():
        return "too_small_or_far"
    return "undetected_while_visible"


def first_loss_sample(t: np.ndarray, detection_age_s: np.ndarray, detection_valid: np.ndarray,
                      lost_max_s: float) -> int | None:
    """The sample at which the run's first loss of the target longer than ``lost_max_s``
    began (None: no such loss). That loss is the first sampled detection age over
    ``lost_max_s``, or the wait for the first detection if that is longer (the same figures
    as :func:`dt2c_drake.analysis.metrics.longest_detection_gap`); it begins at the capture
    time of the last valid detection before it (t[0] for the wait). The sample returned is
    the first one after that time at which the detector reports no detection: the first frame that
    missed the target had been captured by then (the log's rate is not the camera's, so the first
    sample after the last detection may precede that frame)."""
    t = np.asarray(t, dtype=float)
    age = np.asarray(detection_age_s, dtype=float)
    valid = np.asarray(detection_valid, dtype=bool)
    detected = np.flatnonzero(np.isfinite(age))
    if detected.size == 0:  # never detected: lost from the start to the end
        if not t[-1] - t[0] > lost_max_s:
            return None
        start, end = -np.inf, t.size - 1
    elif t[detected[0]] - age[detected[0]] - t[0] > lost_max_s:  # the wait for the first
        start, end = -np.inf, int(detected[0])
    else:
        over = np.flatnonzero(age[detected[0]:] > lost_max_s)
        if over.size == 0:
            return None
        end = int(detected[0] + over[0])
        start = t[end] - age[end]
    missed = np.flatnonzero((t > start) & ~valid)
    missed = missed[missed <= end]
    return int(missed[0]) if missed.size else end


@dataclasses.dataclass(frozen=True)
class Failure:
    """A run's failure: its ``cause`` (one of :data:`FAILURE_CAUSES`; None: a success), its
    time ``time_s`` (a loss: the sample it is classified at; a QP failure: the first one's;
    None for ``never_converged`` and a success) and, for a loss, that sample's index
    ``loss_sample`` (None otherwise)."""

    cause: str | None
    time_s: float | None
    loss_sample: int | None


def classify_failure(log: Log, camera: CameraConfig, projected: ProjectedCameraConfig,
                     layout: MarkerLayout | None = None,
                     params: ExperimentParams | None = None) -> Failure:
    """Why the run of ``log`` fails the success criterion (:func:`metrics.success_failures`),
    from ground truth. The first loss of the target longer than ``success_lost_max_s``
    (:func:`first_loss_sample`) is classified at its sample from the true X_CT by
    :func:`view_cause`, with the limits of ``projected`` (``min_marker_side_px``,
    ``max_view_angle_deg``) and the far plane of ``camera``. A run that never loses the target
    that way but fails on its final error: ``qp_failure`` if the controller counted QP
    failures, else ``never_converged``. A run that succeeds: cause None."""
    p = params or paper_params().experiments
    t = np.asarray(log["t"], dtype=float)
    age = np.asarray(log["detection_age_s"], dtype=float)
    k = first_loss_sample(t, age, log["detection_valid"], p.success_lost_max_s)
    if k is not None:
        R_CT, p_CT = true_X_CT(log)
        cause = view_cause(R_CT[k], p_CT[k], camera_info(camera), layout or marker_layout(),
                           projected.min_marker_side_px, projected.max_view_angle_deg,
                           camera.far_m)
        return Failure(cause, float(t[k]), k)
    e = pose_errors(log)
    if not success_failures(longest_detection_gap(t, age), float(e["position_m"][-1]),
                            float(e["yaw_deg"][-1]), p):
        return Failure(None, None, None)
    qp = np.asarray(log.get("qp_failures", np.zeros(t.size)), dtype=float)
    if qp[-1] > 0:
        return Failure("qp_failure", float(t[np.argmax(qp > 0)]), None)
    return Failure("never_converged", None, None)
