"""The target's pose from marker corners (Sec. III): IPPE PnP per marker or for the board,
flip handling, the moving average, the markers' fusion and the distance-dependent low-pass.

:class:`MarkerPoseEstimator` (corners -> filtered X_CT; its memory is an
:class:`EstimatorState`).
"""

import collections
import dataclasses
import math

import cv2
import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.sensors import CameraInfo

from dt2c_drake.markers import MarkerLayout, marker_layout
from dt2c_drake.params import paper_params
from dt2c_drake.perception.camera_model import (
    Roi,
)
from dt2c_drake.perception.config import DetectorConfig, vision_config
from dt2c_drake.perception.corners import CornerDetector
from dt2c_drake.perception.projection import intrinsic_matrix

_BOARD = -1  # key of the board pose's moving-average window in EstimatorState.windows


# --------------------------------------------------------------------------- pose estimation

@dataclasses.dataclass
class TargetEstimate:
    """The filtered pose of {T} in {C} from one frame."""

    R_CT: np.ndarray
    p_CT: np.ndarray
    num_markers: int
    time: float

    def X_CT(self) -> RigidTransform:
        return RigidTransform(RotationMatrix(self.R_CT), self.p_CT)


@dataclasses.dataclass
class EstimatorState:
    """The estimator's memory: moving-average windows (per marker id, or ``_BOARD``) of
    (time, R, p), the low-pass output (time, R_CT, p_CT), and a count of unusable frames."""

    windows: dict[int, collections.deque] = dataclasses.field(default_factory=dict)
    filtered: tuple[float, np.ndarray, np.ndarray] | None = None
    bad_frames: int = 0

    def copy(self) -> "EstimatorState":
        """A copy to update: new containers; the entries (tuples of a time and arrays that
        nothing modifies in place) are shared. (Equivalent to a deep copy, ten times faster.)
        """
        return EstimatorState(
            {k: collections.deque(w, maxlen=w.maxlen) for k, w in self.windows.items()},
            self.filtered, self.bad_frames)

    def __deepcopy__(self, memo: dict) -> "EstimatorState":
        # Drake clones a Python AbstractValue with copy.deepcopy (at every camera-rate
        # event): the cheap equivalent.
        return self.copy()


@dataclasses.dataclass
class _Pose:
    R: np.ndarray
    p: np.ndarray
    error_px: float


def _rotation_mean(Rs: list[np.ndarray]) -> np.ndarray:
    """The chordal L2 mean of rotation matrices, the rotation nearest (Frobenius) to their
    arithmetic mean: Drake's ``ProjectToRotationMatrix`` of it (scipy's ``Rotation.mean``
    to rounding); one is itself."""
    if len(Rs) == 1:
        return Rs[0]
    return RotationMatrix.ProjectToRotationMatrix(sum(Rs) / len(Rs)).matrix()


def _slerp(R0: np.ndarray, R1: np.ndarray, alpha: float) -> np.ndarray:
    """The rotation alpha of the way from R0 to R1 along the geodesic (Drake's quaternion
    slerp)."""
    q0, q1 = RotationMatrix(R0).ToQuaternion(), RotationMatrix(R1).ToQuaternion()
    return RotationMatrix(q0.slerp(alpha, q1)).matrix()


def _angle_between(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip(a @ b, -1.0, 1.0))))


class MarkerPoseEstimator:
    """Corners (or an image) in, filtered X_CT out; the memory lives in an EstimatorState.

    Per frame:
    1. pose from the corners (``method``):
       - "markers": each marker's pose by ``solvePnP`` with ``SOLVEPNP_IPPE_SQUARE``, then a
         moving average per marker, then the fusion into {T}: R_CT the rotation mean of the
         markers' R_CM (R_MT = I), p_CT the mean of p_CM_i - R_CT p_TM_i (X_CT = X_CM X_MT
         with the fused rotation: a single marker's rotation error times its 0.32 m lever arm
         would otherwise move {T} by centimetres at 6 m).
       - "board": one ``solvePnP`` (``SOLVEPNP_IPPE``, planar) on all visible corners in
         {T}, then the moving average of that pose.
       Flips: IPPE returns the two poses of a plane that explain the corners; a small square
       far away is explained almost equally well by both (its normal mirrored about the line
       of sight): one marker at 6 m and 45 degrees with 0.3 px corner noise, the flipped pose
       fits better in 30 % of the frames, by up to 3x. Both IPPE solutions are polished by
       Levenberg-Marquardt; those whose RMS reprojection error is within ``ambiguity_ratio``
       of the best one's (and below ``max_reprojection_error_px``) are candidates. With a
       reference normal (for a marker, the board's from all visible corners, a 0.74 m
       baseline instead of 0.2 m; for the board, the previous estimate's) the candidate
       closest to it is taken, and rejected if still more than ``max_normal_deviation_deg``
       off (a locked-in wrong estimate thus heals itself: once the data excludes it, frames
       are rejected until the memory times out). Without a reference (the first frame, or
       after a gap) the best candidate is taken, unless the two candidates' normals differ
       by more than ``max_normal_deviation_deg`` and the worse one fits less than
       ``acquisition_ratio`` times worse. Then a single marker's frame is rejected; for two
       or more markers, the two poses' midpoint (rotation halfway along the geodesic, mean
       position) is taken if their normals are within twice ``max_normal_deviation_deg``
       of each other (it is then within that of both), else the frame is rejected. (A board
       straight on, far away, is such a flip: both poses tilt by about the same angle to
       either side of the line of sight; on GL-rendered images at the paper's 4.75 m start
       they are 30.5 degrees apart, and rejecting such frames loses the board for 5.3 s.)
       The midpoint rule against rejecting (projected corners, 0.3 px, 300 seeds): the first
       frame of two markers at 6 m straight on is usable in every seed against 90 %, of the
       board at 6 m and 20 degrees in every seed against 94 %; the worst normal errors are
       18 and 20 degrees against 18 and 4 (of fewer frames). It changes no figure of
       ``dt2c bench vision`` and no projected run. The flip handling as a whole (projected
       corners, 0.3 px, 200 seeds each, without the midpoint rule): one marker at 6 m / 45
       deg and at 4.75 m / 30 deg after a 4-marker start, 0 flips in 2000 frames each (4 %
       rejected); first frames at 4.75 and 6 m, 0 / 20 / 45 deg: 4 markers, 3, or 2 side by
       side 86-100 % accepted, none off by more than 20 deg; 2 one above the other 6-97 %
       accepted, 0-4.5 % off; one marker 9-69 % accepted, 2.5-8.5 % off.
    2. the distance-dependent low-pass (Sec. III): gain (weight of the new pose) 1 up to
       ``no_filter_below_m`` (the paper's 2.5 m), falling linearly to ``lowpass_gain_far`` at
       ``lowpass_far_m`` and constant beyond; positions blend linearly, rotations along the
       geodesic (slerp).
    A memory older than ``history_timeout_s`` is forgotten (the moving averages and the
    low-pass restart from the new measurement).

    Default "markers" (the paper's; ``detector.method`` in ``data/vision.yaml``). "board"
    against it, measured with ``dt2c_drake.bench.vision`` (848 x 480, one frame, medians per
    case): position error 0.06-1.02 % of the distance against 0.09-1.34 %
    for the fused single markers on rendered images, 0.05-0.57 % against 0.12-1.65 % on
    projected corners (0.3 px noise); orientation at 45 degrees 0.08-1.04 against
    0.21-3.28 deg (rendered), 0.09-1.59 against 0.24-2.00 deg (projected). Straight on at
    4.75-6 m one frame's tilt is ill-conditioned for both (a 5 degree tilt moves the corners
    by about 0.3 px): projected, 4-6 deg for the board against 8-10 deg for the markers; the
    markers' smaller rendered figure there (1-3 deg) is an artefact: the aliased render of a
    frontal marker is a perfect square, which IPPE maps to exactly frontal.
    """

    def __init__(self, info: CameraInfo, layout: MarkerLayout | None = None,
                 config: DetectorConfig | None = None,
                 no_filter_below_m: float | None = None) -> None:
        self.info = info
        self.layout = layout or marker_layout()
        self.config = config or vision_config().detector
        self.config.validate()
        self.no_filter_below_m = (paper_params().vision.no_filter_below_m
                                  if no_filter_below_m is None else no_filter_below_m)
        self._K = intrinsic_matrix(info)
        self._corner_detector = CornerDetector(self.layout, self.config.corner_refinement)

    @staticmethod
    def new_state() -> EstimatorState:
        return EstimatorState()

    def detect_corners(self, image: np.ndarray, pixel_offset_px: float = 0.0,
                       roi: Roi | None = None) -> dict[int, np.ndarray]:
        """The layout's marker corners in ``image`` (see CornerDetector.detect), shifted by
        ``pixel_offset_px`` (the rendered camera's pixel convention, see camera.py), in the
        camera's pixels. ``roi``: ``image`` is that region of the camera's image (None: the
        whole image). Raises ValueError if the image is unusable or its size is not the
        camera's (or the region's)."""
        info = self.info
        roi = roi or Roi.whole(info)
        if np.ndim(image) >= 2 and np.shape(image)[:2] != (roi.height, roi.width):
            raise ValueError(f"image: expected {roi.width} x {roi.height} (the camera's"
                             f"{'' if roi.is_whole(info) else f' region at ({roi.x0}, {roi.y0})'}"
                             f"), got {np.shape(image)[1]} x {np.shape(image)[0]}")
        corners = self._corner_detector.detect(image, max(info.width(), info.height()))
        offset = np.array([roi.x0 + pixel_offset_px, roi.y0 + pixel_offset_px])
        return {k: c + offset for k, c in corners.items()}

    def detection_roi(self, corners: dict[int, np.ndarray]) -> Roi:
        """Where to look for the markers in the next frame, from this frame's ``corners``
        (the camera's pixels): the whole image unless every marker of the layout is in
        ``corners``; else their bounding box grown by ``roi_margin_px`` on every side, with
        the principal point (:meth:`Roi.around`)."""
        if len(corners) < len(self.layout.ids):
            return Roi.whole(self.info)
        uv = np.concatenate(list(corners.values()))
        (u_min, v_min), (u_max, v_max) = uv.min(axis=0).tolist(), uv.max(axis=0).tolist()
        margin = self.config.roi_margin_px
        return Roi.around(u_min - margin, v_min - margin, u_max + margin, v_max + margin,
                          self.info)

    def update(self, state: EstimatorState, corners: dict[int, np.ndarray], t: float
               ) -> TargetEstimate | None:
        """Fuses one frame's corners (id -> 4 x 2, OpenCV order) captured at time ``t``;
        updates ``state``. Returns None when no marker gives a usable pose."""
        self._forget_old(state, t)
        corners = {k: np.asarray(c, dtype=float) for k, c in corners.items()
                   if k in self.layout.ids and np.all(np.isfinite(c))
                   and np.shape(c) == (4, 2)}
        if not corners:
            return None
        reference = state.filtered[1][:, 2] if state.filtered is not None else None
        board = self._solve(np.concatenate([self.layout.corners_T(k) for k in corners]),
                            np.concatenate(list(corners.values())), cv2.SOLVEPNP_IPPE,
                            reference)
        if self.config.method == "board":
            if board is None:
                return None
            R_CT, p_CT = self._push(state, _BOARD, t, board.R, board.p)
            n_used = len(corners)
        else:
            fused = self._fuse_markers(state, corners, t,
                                       board.R[:, 2] if board is not None else reference)
            if fused is None:
                return None
            R_CT, p_CT, n_used = fused
        R_CT, p_CT = self._low_pass(state, t, R_CT, p_CT)
        return TargetEstimate(R_CT=R_CT, p_CT=p_CT, num_markers=n_used, time=t)

    def update_from_image(self, state: EstimatorState, image: np.ndarray, t: float,
                          pixel_offset_px: float = 0.0) -> TargetEstimate | None:
        return self.update(state, self.detect_corners(image, pixel_offset_px), t)

    def lowpass_gain(self, distance_m: float) -> float:
        """Weight of a new pose in the low-pass at this distance (1: no filtering)."""
        c = self.config
        x = (distance_m - self.no_filter_below_m) / (c.lowpass_far_m - self.no_filter_below_m)
        return float(1.0 - (1.0 - c.lowpass_gain_far) * np.clip(x, 0.0, 1.0))

    # ---- internals

    def _solve(self, points_P: np.ndarray, uv: np.ndarray, flag: int,
               reference_normal: np.ndarray | None) -> _Pose | None:
        """The pose of frame P (whose points are ``points_P``) from their pixels, the IPPE
        flip resolved with ``reference_normal`` (see the class docstring)."""
        points_P, uv = points_P.astype(np.float64), uv.astype(np.float64)
        try:
            _, rvecs, tvecs, _ = cv2.solvePnPGeneric(points_P, uv, self._K, None, flags=flag)
            found = [(r, t) for r, t in zip(rvecs, tvecs, strict=True)
                     if np.all(np.isfinite(r)) and np.all(np.isfinite(t))]
            if not found:  # IPPE returns NaN on some exact (noise-free) point sets
                _, rvecs, tvecs, _ = cv2.solvePnPGeneric(points_P, uv, self._K, None,
                                                         flags=cv2.SOLVEPNP_SQPNP)
                found = list(zip(rvecs, tvecs, strict=True))
            solutions = sorted((self._refine(points_P, uv, r, t) for r, t in found),
                               key=lambda s: s.error_px)
        except cv2.error:
            return None
        if not solutions:
            return None
        best_error = solutions[0].error_px
        candidates = [s for s in solutions[:2]
                      if s.error_px <= min(self.config.max_reprojection_error_px,
                                           self.config.ambiguity_ratio * best_error + 1e-9)
                      and s.p[2] > 0.0]
        if not candidates:
            return None
        if reference_normal is not None:
            best = max(candidates, key=lambda s: float(s.R[:, 2] @ reference_normal))
            if (_angle_between(best.R[:, 2], reference_normal)
                    > self.config.max_normal_deviation_deg):
                return None
            return best
        if len(candidates) == 1:
            return candidates[0]
        best, other = candidates
        flip_deg = _angle_between(best.R[:, 2], other.R[:, 2])
        if flip_deg <= self.config.max_normal_deviation_deg:
            return best  # no flip
        if len(points_P) == 4:
            return None  # one marker: its reprojection errors cannot tell a flip apart
        if other.error_px >= self.config.acquisition_ratio * best.error_px:
            return best  # a flip the reprojection errors tell apart
        # A flip of two or more markers that nothing tells apart (e.g. a board straight on,
        # far away): the midpoint of the two poses is within half their angle of either, i.e.
        # within max_normal_deviation_deg of both if they are within twice that of each other.
        if flip_deg > 2.0 * self.config.max_normal_deviation_deg:
            return None
        R, p = _slerp(best.R, other.R, 0.5), 0.5 * (best.p + other.p)
        error = self._rms_error(points_P, uv, cv2.Rodrigues(R)[0], p)
        return _Pose(R, p, error) if error <= self.config.max_reprojection_error_px else None

    def _refine(self, points_P: np.ndarray, uv: np.ndarray, rvec: np.ndarray,
                tvec: np.ndarray) -> _Pose:
        """IPPE's solution polished by Levenberg-Marquardt on the reprojection error (IPPE is
        exact only without noise: on the board at 2.5 m straight on, its orientation error
        falls from 3.6 to 1.5 degrees median), with its RMS reprojection error (px)."""
        rvec, tvec = cv2.solvePnPRefineLM(points_P, uv, self._K, None, rvec.copy(),
                                          tvec.copy())
        return _Pose(cv2.Rodrigues(rvec)[0], tvec.ravel(),
                     self._rms_error(points_P, uv, rvec, tvec))

    def _rms_error(self, points_P: np.ndarray, uv: np.ndarray, rvec: np.ndarray,
                   tvec: np.ndarray) -> float:
        """RMS reprojection error (px) of the pose (rvec, tvec) of frame P in {C}."""
        projected = cv2.projectPoints(points_P, rvec, tvec, self._K, None)[0].reshape(-1, 2)
        return float(np.sqrt(np.mean(np.sum((projected - uv) ** 2, axis=1))))

    def _fuse_markers(self, state: EstimatorState, corners: dict[int, np.ndarray], t: float,
                      board_normal: np.ndarray | None
                      ) -> tuple[np.ndarray, np.ndarray, int] | None:
        smoothed = {}
        corners_M = self.layout.corners_M()
        for k, uv in corners.items():
            pose = self._solve(corners_M, uv, cv2.SOLVEPNP_IPPE_SQUARE, board_normal)
            if pose is None:
                continue
            if (board_normal is not None and _angle_between(pose.R[:, 2], board_normal)
                    > self.config.max_normal_deviation_deg):
                continue
            smoothed[k] = self._push(state, k, t, pose.R, pose.p)
        if not smoothed:
            return None
        R_CT = _rotation_mean([R for R, _ in smoothed.values()])
        p_CT = np.mean([p - R_CT @ self.layout.p_TM(k) for k, (_, p) in smoothed.items()],
                       axis=0)
        return R_CT, p_CT, len(smoothed)

    def _push(self, state: EstimatorState, key: int, t: float, R: np.ndarray, p: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
        """Adds (R, p) to window ``key``; returns the window's mean pose."""
        window = state.windows.setdefault(
            key, collections.deque(maxlen=self.config.moving_average_window))
        window.append((t, R, p))
        return (_rotation_mean([s[1] for s in window]),
                np.mean([s[2] for s in window], axis=0))

    def _low_pass(self, state: EstimatorState, t: float, R: np.ndarray, p: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
        if state.filtered is not None:
            _, R_prev, p_prev = state.filtered
            alpha = self.lowpass_gain(float(np.linalg.norm(p)))
            R, p = _slerp(R_prev, R, alpha), p_prev + alpha * (p - p_prev)
        state.filtered = (t, R, p)
        return R, p

    def _forget_old(self, state: EstimatorState, t: float) -> None:
        horizon = t - self.config.history_timeout_s
        for key in list(state.windows):
            window = state.windows[key]
            while window and window[0][0] < horizon:
                window.popleft()
            if not window:
                del state.windows[key]
        if state.filtered is not None and state.filtered[0] < horizon:
            state.filtered = None
