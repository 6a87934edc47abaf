"""The four-ArUco target-pose detector (Sec. III) and the projected-camera mode.

Pipeline (paper, Sec. III): detect the ArUco markers in the colour image, estimate their
poses, smooth them with a moving average, fuse them into the pose of {T} (the rectangle's
centre) and low-pass the result with a gain that falls linearly with the distance, with no
filtering below ``paper_params().vision.no_filter_below_m`` (2.5 m).

Core (plain arrays, no systems): :class:`CornerDetector` (image -> marker corners) and
:class:`MarkerPoseEstimator` (corners -> filtered X_CT; its memory is an
:class:`EstimatorState`), :func:`visible_marker_corners` and :func:`target_visibility`
(ground truth -> what the camera sees).
Systems: :class:`MarkerDetector` (input ``color_image``) and
:class:`ProjectedMarkerDetector` (inputs ``X_WC``, ``X_WT``: ground-truth corners through the
same intrinsics, with noise, dropped frames, latency and FoV clipping). Both have the outputs
``X_CT``, ``valid``, ``measurement_time``, ``num_markers`` (state reads, camera rate), so a
scenario switches camera modes with nothing else changed (:func:`add_target_sensing`).
:class:`TargetVisibility` gives the metrics ``T_in_image`` and ``n_markers_visible``.

Our tunables (not the paper's) are in ``dt2c_drake/data/vision.yaml`` (:func:`vision_config`).
"""

import collections
import copy
import dataclasses
import functools
import logging
import math
from pathlib import Path

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import (
    Context,
    DiagramBuilder,
    LeafSystem,
    OutputPort,
    State,
)
from pydrake.systems.sensors import CameraInfo, ImageRgba8U

from dt2c_drake.camera import (
    RENDERED_PIXEL_OFFSET_PX,
    CameraConfig,
    Roi,
    add_eye_in_hand_camera,
    camera_info,
)
from dt2c_drake.config import ConfigError, load_typed
from dt2c_drake.kinematics import axis_angle, quaternion
from dt2c_drake.markers import MarkerLayout, marker_layout
from dt2c_drake.params import paper_params

_log = logging.getLogger(__name__)

VISION_CONFIG_FILE = Path(__file__).parent / "data" / "vision.yaml"
CAMERA_MODES = ("rendered", "projected")
DETECTOR_SYSTEM_NAME = "marker_detector"

_BOARD = -1  # key of the board pose's moving-average window in EstimatorState.windows
_RELEASE_TOLERANCE_S = 1e-9  # a frame due within this of an event is released by it

# Around a marker the detector reads the pixels within ArUco's largest adaptive-threshold
# window (23 px: 11 px each way), its minimum distance to the image border (3 px) and the
# edge fit's profiles (2 px outside the marker): a region of interest's margin must be at
# least this, or the region's edge would change what is read. With the default margins the
# corners are the whole frame's to float32 rounding (``dt2c bench vision``).
ROI_MIN_MARGIN_PX = 16.0


# --------------------------------------------------------------------------- configuration

@dataclasses.dataclass
class DetectorConfig:
    """Our tuning of the detector (values and reasons in ``data/vision.yaml``)."""

    method: str = dataclasses.field(default="", metadata={"choices": ("board", "markers")})
    corner_refinement: str = dataclasses.field(default="",
                                               metadata={"choices": ("edges", "subpix")})
    moving_average_window: int = 0
    history_timeout_s: float = math.nan
    lowpass_far_m: float = math.nan
    lowpass_gain_far: float = math.nan
    ambiguity_ratio: float = math.nan
    acquisition_ratio: float = math.nan
    max_normal_deviation_deg: float = math.nan
    max_reprojection_error_px: float = math.nan
    latency_s: float = math.nan
    region_of_interest: bool = False
    roi_margin_px: float = math.nan

    def validate(self, source: str = "detector") -> None:
        if self.method not in ("board", "markers"):
            raise ConfigError(f"{source}: method must be 'board' or 'markers', got "
                              f"{self.method!r}")
        if self.corner_refinement not in ("edges", "subpix"):
            raise ConfigError(f"{source}: corner_refinement must be 'edges' or 'subpix', got "
                              f"{self.corner_refinement!r}")
        if self.moving_average_window < 1:
            raise ConfigError(f"{source}: moving_average_window must be >= 1, got "
                              f"{self.moving_average_window}")
        if not 0.0 < self.lowpass_gain_far <= 1.0:
            raise ConfigError(f"{source}: lowpass_gain_far must be in (0, 1], got "
                              f"{self.lowpass_gain_far}")
        if not self.lowpass_far_m > paper_params().vision.no_filter_below_m:
            raise ConfigError(f"{source}: lowpass_far_m must exceed the paper's "
                              f"no-filter distance, got {self.lowpass_far_m}")
        for name in ("history_timeout_s", "ambiguity_ratio", "acquisition_ratio",
                     "max_normal_deviation_deg",
                     "max_reprojection_error_px"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"{source}: {name} must be positive, got "
                                  f"{getattr(self, name)}")
        if not self.latency_s >= 0.0:
            raise ConfigError(f"{source}: latency_s must be >= 0, got {self.latency_s}")
        if not self.roi_margin_px >= ROI_MIN_MARGIN_PX:
            raise ConfigError(f"{source}: roi_margin_px must be >= {ROI_MIN_MARGIN_PX} (the "
                              f"pixels the detector reads around a marker), got "
                              f"{self.roi_margin_px}")


@dataclasses.dataclass
class ProjectedCameraConfig:
    """The projected-camera mode's imperfections (ours; values in ``data/vision.yaml``)."""

    pixel_noise_px: float = math.nan
    drop_probability: float = math.nan
    min_marker_side_px: float = math.nan
    max_view_angle_deg: float = math.nan
    seed: int = 0

    def validate(self, source: str = "projected") -> None:
        if not self.pixel_noise_px >= 0.0:
            raise ConfigError(f"{source}: pixel_noise_px must be >= 0, got "
                              f"{self.pixel_noise_px}")
        if not 0.0 <= self.drop_probability < 1.0:
            raise ConfigError(f"{source}: drop_probability must be in [0, 1), got "
                              f"{self.drop_probability}")
        if not self.min_marker_side_px >= 0.0:
            raise ConfigError(f"{source}: min_marker_side_px must be >= 0, got "
                              f"{self.min_marker_side_px}")
        if not 0.0 < self.max_view_angle_deg <= 90.0:
            raise ConfigError(f"{source}: max_view_angle_deg must be in (0, 90], got "
                              f"{self.max_view_angle_deg}")


@dataclasses.dataclass
class VisionConfig:
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    detector: DetectorConfig = dataclasses.field(default_factory=DetectorConfig)
    projected: ProjectedCameraConfig = dataclasses.field(default_factory=ProjectedCameraConfig)

    def validate(self, source: str) -> None:
        self.camera.validate(f"{source}: camera")
        self.detector.validate(f"{source}: detector")
        self.projected.validate(f"{source}: projected")


def load_vision_config(filename: str | Path = VISION_CONFIG_FILE) -> VisionConfig:
    return load_typed(VisionConfig, filename)


@functools.cache
def _default_vision_config() -> VisionConfig:
    return load_vision_config()


def vision_config() -> VisionConfig:
    """The project's vision tuning (``data/vision.yaml``); a fresh copy on every call."""
    return copy.deepcopy(_default_vision_config())


# --------------------------------------------------------------------------- geometry

def _K(info: CameraInfo) -> np.ndarray:
    return np.asarray(info.intrinsic_matrix(), dtype=float)


def project_points(R_CP: np.ndarray, p_CP: np.ndarray, points_P: np.ndarray,
                   info: CameraInfo) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2; OpenCV convention, pixel centres at integers) and depths
    (N,) of ``points_P`` (N, 3) in a frame P at pose (R_CP, p_CP) in {C}."""
    p_C = points_P @ R_CP.T + p_CP
    depth = p_C[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (p_C @ _K(info).T)[:, :2] / depth[:, None]
    return uv, depth


def marker_view_angles_deg(R_CT: np.ndarray, p_CT: np.ndarray, layout: MarkerLayout
                           ) -> np.ndarray:
    """Every marker's viewing angle (degrees, layout order) with {T} at (R_CT, p_CT) in {C}:
    the angle between its normal z_T and the line from its centre to the camera (0: head on;
    90 and beyond: edge on, or seen from behind)."""
    p_CM = layout.centres_T() @ R_CT.T + p_CT
    cos_view = -(p_CM @ R_CT[:, 2]) / np.linalg.norm(p_CM, axis=1)
    return np.degrees(np.arccos(np.clip(cos_view, -1.0, 1.0)))


@dataclasses.dataclass(frozen=True)
class MarkerViews:
    """Every marker of a layout (layout order) as the camera sees it with {T} at (R_CT, p_CT)
    in {C} (:func:`marker_views`)."""

    uv: np.ndarray  # (markers, 4, 2) image corners, OpenCV order
    in_image: np.ndarray  # (markers,) all four corners in front of the camera, in the image
    view_angle_deg: np.ndarray  # (markers,) marker_view_angles_deg (90 or more: not facing)
    shortest_side_px: np.ndarray  # (markers,)
    farthest_m: np.ndarray  # (markers,) the largest depth of its corners


def marker_views(R_CT: np.ndarray, p_CT: np.ndarray, info: CameraInfo, layout: MarkerLayout
                 ) -> MarkerViews:
    """What the projected camera's rules look at, for all markers at once (the same
    arithmetic as :func:`project_points` per marker)."""
    corners_T = layout.corners_M()[None, :, :] + layout.centres_T()[:, None, :]  # (m, 4, 3)
    p_C = corners_T @ R_CT.T + p_CT
    depth = p_C[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (p_C @ _K(info).T)[..., :2] / depth[..., None]
        sides = np.linalg.norm(uv - np.roll(uv, -1, axis=1), axis=2)
        inside = ((uv[..., 0] >= -0.5) & (uv[..., 0] <= info.width() - 0.5)
                  & (uv[..., 1] >= -0.5) & (uv[..., 1] <= info.height() - 0.5)).all(axis=1)
    return MarkerViews(uv=uv, in_image=(depth > 0.0).all(axis=1) & inside,
                       view_angle_deg=marker_view_angles_deg(R_CT, p_CT, layout),
                       shortest_side_px=sides.min(axis=1), farthest_m=depth.max(axis=1))


def visible_marker_corners(R_CT: np.ndarray, p_CT: np.ndarray, info: CameraInfo,
                           layout: MarkerLayout, min_side_px: float = 0.0,
                           max_view_angle_deg: float = 90.0) -> dict[int, np.ndarray]:
    """The image corners (4 x 2, OpenCV order) of every marker the camera sees with {T} at
    (R_CT, p_CT) in {C} (:func:`marker_views`): all four corners in front of the camera and
    inside the image, its face towards the camera and its viewing angle at most
    ``max_view_angle_deg``, its shortest side at least ``min_side_px``."""
    views = marker_views(R_CT, p_CT, info, layout)
    seen = (views.in_image & (views.view_angle_deg < 90.0)
            & ~(views.view_angle_deg > max_view_angle_deg)
            & ~(views.shortest_side_px < min_side_px))
    return {layout.markers[i].id: views.uv[i] for i in np.flatnonzero(seen).tolist()}


def target_visibility(X_CT: RigidTransform, info: CameraInfo,
                      layout: MarkerLayout | None = None) -> tuple[bool, int]:
    """(T_in_image, n_markers_visible) for the true X_CT: whether the origin of {T} projects
    inside the image in front of the camera, and how many markers are entirely visible."""
    layout = layout or marker_layout()
    R_CT, p_CT = X_CT.rotation().matrix(), X_CT.translation()
    uv, depth = project_points(R_CT, p_CT, np.zeros((1, 3)), info)
    T_in_image = bool(depth[0] > 0.0 and -0.5 <= uv[0, 0] <= info.width() - 0.5
                      and -0.5 <= uv[0, 1] <= info.height() - 0.5)
    return T_in_image, len(visible_marker_corners(R_CT, p_CT, info, layout))


# --------------------------------------------------------------------------- corner detection

def _detector_parameters(refinement: str) -> cv2.aruco.DetectorParameters:
    p = cv2.aruco.DetectorParameters()
    # Small far markers (about 14 px across at 6 m at 848 px, 10 px wide at 45 degrees):
    # accept smaller candidates, and read each bit from a finer resampling of its cell
    # (default 4 px per cell, 0.13 margin); measured at 6 m and 45 degrees, 848 x 480: 2.65
    # instead of 2.2 markers per frame.
    p.minMarkerPerimeterRate = 0.02
    p.perspectiveRemovePixelPerCell = 10
    p.perspectiveRemoveIgnoredMarginPerCell = 0.2
    p.cornerRefinementMethod = (cv2.aruco.CORNER_REFINE_SUBPIX if refinement == "subpix"
                                else cv2.aruco.CORNER_REFINE_NONE)
    return p


class CornerDetector:
    """ArUco marker corners in an image: ``detect(image) -> {id: 4 x 2 corners}``.

    ``corner_refinement`` "edges" refines ArUco's pixel-accurate contour corners by fitting a
    line to each outer edge of the marker (sub-pixel 50 % crossings of the intensity profile
    across the edge, from inside the black border to the white surround) and intersecting the
    lines. On the rendered markers OpenCV's cornerSubPix places the corners 0.4-0.8 px inside
    the marker at every distance, a 5 % scale (depth) error of a 14 px marker at 6 m; the edge
    fit leaves 0.0-0.4 px. ``bench_vision --corners subpix`` against the default: corners' RMS
    distance to their projections 0.62-0.90 px against 0.34-0.84 px, single-marker fusion
    position errors 0.55-7.3 % of the distance against 0.09-1.34 %, board 0.06-1.9 % against
    0.06-1.0 % (medians per case).
    """

    _SAMPLES_PER_SIDE = 8
    _PROFILE_STEPS = 17
    _OUTSIDE_PX = 2.0       # how far the profile reaches outside the marker
    _INSIDE_CELLS = 0.7     # and inside: within the one-cell-wide black border
    _MIN_CONTRAST = 40.0    # grey levels between border and surround
    _MAX_SHIFT_PX = 2.0     # a refined corner further than this from ArUco's: keep ArUco's

    def __init__(self, layout: MarkerLayout, corner_refinement: str = "edges") -> None:
        self._layout = layout
        self._ids = set(layout.ids)
        self._cells = layout.aruco_dictionary().markerSize + 2
        self._refine_edges = corner_refinement == "edges"
        self._parameters = _detector_parameters(corner_refinement)
        self._perimeter_rates = (self._parameters.minMarkerPerimeterRate,
                                 self._parameters.maxMarkerPerimeterRate)
        self._detector = cv2.aruco.ArucoDetector(layout.aruco_dictionary(), self._parameters)
        self._scale = 1.0  # of the perimeter rates the detector has now

    def detect(self, image: np.ndarray, whole_size_px: int | None = None
               ) -> dict[int, np.ndarray]:
        """Corners (4 x 2 float, OpenCV order TL, TR, BR, BL) of the layout's markers found
        in ``image``: grey (H x W) or RGB / RGBA (H x W x 3|4), uint8. Other ids are ignored;
        a marker id found twice is dropped. Raises ValueError on an unusable image.

        ``whole_size_px``: the largest side of the image ``image`` is a region of (None: it
        is the whole image; corners in ``image``'s pixels). ArUco's marker size limits are
        fractions of the image's largest side; they are rescaled so that the region finds
        the markers the whole image would."""
        gray = _to_gray(image)
        scale = 1.0 if whole_size_px is None else whole_size_px / max(gray.shape)
        if scale != self._scale:
            low, high = self._perimeter_rates
            self._parameters.minMarkerPerimeterRate = low * scale
            self._parameters.maxMarkerPerimeterRate = high * scale
            self._detector.setDetectorParameters(self._parameters)
            self._scale = scale
        corners, ids, _ = self._detector.detectMarkers(gray)
        if ids is None:
            return {}
        found: dict[int, np.ndarray] = {}
        duplicated = set()
        for c, marker_id in zip(corners, ids.ravel().tolist(), strict=True):
            if marker_id not in self._ids:
                continue
            if marker_id in found:
                duplicated.add(marker_id)
            found[marker_id] = c.reshape(4, 2).astype(float)
        for marker_id in duplicated:
            del found[marker_id]
        if self._refine_edges and found:
            keys = list(found)
            refined = self._refine_on_edges(gray, np.stack([found[k] for k in keys]))
            found = dict(zip(keys, refined, strict=True))
        return found

    def _refine_on_edges(self, gray: np.ndarray, C: np.ndarray) -> np.ndarray:
        """C: (M, 4, 2) corners, clockwise on screen (TL, TR, BR, BL). Returns refined C."""
        A = C                                   # side k runs from corner k ...
        B = np.roll(C, -1, axis=1)              # ... to corner k + 1
        length = np.linalg.norm(B - A, axis=2)  # (M, 4)
        d = (B - A) / length[..., None]
        n = np.stack([d[..., 1], -d[..., 0]], axis=-1)  # outward normal (image y down)
        inside = np.minimum(self._OUTSIDE_PX,
                            self._INSIDE_CELLS * length.min(axis=1) / self._cells)  # (M,)
        tau = np.linspace(0.0, 1.0, self._PROFILE_STEPS)
        t = -inside[:, None] + tau[None, :] * (inside[:, None] + self._OUTSIDE_PX)  # (M, T)
        s = np.linspace(0.15, 0.85, self._SAMPLES_PER_SIDE)
        P = A[:, :, None, :] + s[None, None, :, None] * (B - A)[:, :, None, :]  # (M,4,S,2)
        Q = P[:, :, :, None, :] + t[:, None, None, :, None] * n[:, :, None, None, :]
        prof = cv2.remap(gray.astype(np.float32),
                         np.ascontiguousarray(Q[..., 0], dtype=np.float32).reshape(-1, 1),
                         np.ascontiguousarray(Q[..., 1], dtype=np.float32).reshape(-1, 1),
                         cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
                         ).reshape(Q.shape[:-1]).astype(float)          # (M,4,S,T)
        outer = t > 0.0                                                  # (M, T)
        lo = np.where(~outer[:, None, None, :], prof, np.inf).min(axis=-1)
        hi = np.where(outer[:, None, None, :], prof, -np.inf).max(axis=-1)
        level = 0.5 * (lo + hi)
        above = prof >= level[..., None]
        j = np.clip(np.argmax(above, axis=-1), 1, self._PROFILE_STEPS - 1)  # first crossing
        p0 = np.take_along_axis(prof, (j - 1)[..., None], axis=-1)[..., 0]
        p1 = np.take_along_axis(prof, j[..., None], axis=-1)[..., 0]
        frac = np.clip((level - p0) / np.maximum(p1 - p0, 1e-9), 0.0, 1.0)
        t0 = np.take_along_axis(np.broadcast_to(t[:, None, None, :], prof.shape),
                                (j - 1)[..., None], axis=-1)[..., 0]
        dt = (inside + self._OUTSIDE_PX) / (self._PROFILE_STEPS - 1)
        t_edge = t0 + frac * dt[:, None, None]
        X = P + t_edge[..., None] * n[:, :, None, :]                    # (M,4,S,2)
        w = (hi - lo > self._MIN_CONTRAST).astype(float)                 # (M,4,S)
        # Total-least-squares line per side: centroid and principal direction.
        count = w.sum(axis=-1)                                           # (M,4)
        m = (w[..., None] * X).sum(axis=2) / np.maximum(count, 1.0)[..., None]
        D = X - m[:, :, None, :]
        sxx = (w * D[..., 0] ** 2).sum(-1)
        syy = (w * D[..., 1] ** 2).sum(-1)
        sxy = (w * D[..., 0] * D[..., 1]).sum(-1)
        angle = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
        u = np.stack([np.cos(angle), np.sin(angle)], axis=-1)            # (M,4,2)
        # Corner k is where side k - 1 meets side k.
        m1, u1 = np.roll(m, 1, axis=1), np.roll(u, 1, axis=1)
        det = u1[..., 0] * (-u[..., 1]) - u1[..., 1] * (-u[..., 0])
        r = m - m1
        with np.errstate(divide="ignore", invalid="ignore"):
            a = (r[..., 0] * (-u[..., 1]) - r[..., 1] * (-u[..., 0])) / det
            refined = m1 + a[..., None] * u1
        good = ((count >= 3).all(axis=1) & (np.abs(det) > 0.2).all(axis=1)
                & (np.linalg.norm(refined - C, axis=2) < self._MAX_SHIFT_PX).all(axis=1))
        return np.where(good[:, None, None], refined, C)


class SensorNoise:
    """Seeded Gaussian sensor noise of ``sigma`` grey levels for images of ``shape`` (H, W):
    ``noise(image, frame)`` is the image in grey levels plus frame ``frame``'s noise, clipped
    to uint8 (reproducible: a function of (seed, frame) only).

    Drawing 848 x 480 normal samples costs about 1.1 ms a frame (cv2.randn; numpy's normal
    5 ms); instead ``bank_size`` larger fields are drawn once (seeded) and each frame takes
    one of them at an offset of up to ``2 margin`` pixels both ways, chosen from (seed,
    frame): a view, added with saturation (measured on 2026-12-15: 0.3 ms on a grey frame,
    0.65 ms from the rendered RGBA frame with its grey conversion, 0.85 ms in the simulation
    loop; a fresh draw costs the 1.1 ms above on top). Two frames share a pixel's noise
    only if they draw the same field and offset (probability 1 / (bank_size (2 margin + 1)^2),
    about 3e-5): the noise is independent from pixel to pixel and, in effect, frame to frame.
    """

    def __init__(self, shape: tuple[int, int], sigma: float, seed: int, bank_size: int = 8,
                 margin: int = 32) -> None:
        if not sigma >= 0.0:
            raise ValueError(f"SensorNoise: sigma must be >= 0, got {sigma}")
        self._shape = tuple(shape)
        self._seed = int(seed)
        self._margin = margin
        height, width = self._shape
        self._bank = np.empty((bank_size, height + 2 * margin, width + 2 * margin), np.int16)
        cv2.setRNGSeed(self._seed)
        for field in self._bank:
            cv2.randn(field, 0.0, float(sigma))

    def __call__(self, image: np.ndarray, frame: int, roi: Roi | None = None) -> np.ndarray:
        """``roi``: ``image`` is this region of the frame (None: the whole frame); it gets
        the frame's noise there."""
        gray = _to_gray(image)
        height, width = self._shape
        roi = roi or Roi(0, 0, width, height)
        if not (roi.fits(width, height) and gray.shape == (roi.height, roi.width)):
            raise ValueError(f"image: expected {width} x {height} or a region of it for the "
                             f"sensor noise, got {gray.shape[1]} x {gray.shape[0]} as {roi}")
        index, dy, dx = np.random.default_rng([self._seed, int(frame)]).integers(
            0, [len(self._bank), 2 * self._margin + 1, 2 * self._margin + 1])
        dy, dx = dy + roi.y0, dx + roi.x0
        window = self._bank[index, dy:dy + roi.height, dx:dx + roi.width]
        return cv2.add(gray, window, dtype=cv2.CV_8U)  # saturates: clipped, not wrapped


def _to_gray(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"image: expected uint8 pixels, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        gray = image
    elif image.ndim == 3 and image.shape[2] == 4:
        gray = cv2.cvtColor(image, cv2.COLOR_RGBA2GRAY)
    elif image.ndim == 3 and image.shape[2] == 3:
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    else:
        raise ValueError(f"image: expected H x W, H x W x 3 or H x W x 4, got shape "
                         f"{image.shape}")
    if gray.shape[0] < 8 or gray.shape[1] < 8:
        raise ValueError(f"image: too small ({gray.shape[1]} x {gray.shape[0]})")
    return np.ascontiguousarray(gray)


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
    """The chordal L2 mean of rotation matrices (quaternion eigenvector mean, sign free):
    the rotation of the unit eigenvector of sum_i q_i q_i^T with the largest eigenvalue."""
    if len(Rs) == 1:
        return Rs[0]
    q = np.array([quaternion(R.tolist()) for R in Rs])
    w, x, y, z = np.linalg.eigh(q.T @ q)[1][:, -1].tolist()
    return np.array([[1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
                     [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
                     [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)]])


def _slerp(R0: np.ndarray, R1: np.ndarray, alpha: float) -> np.ndarray:
    """The rotation alpha of the way from R0 to R1 along the geodesic: R0 exp(alpha theta
    [u]x), (theta, u) the axis-angle of R0^T R1 (Rodrigues' formula)."""
    theta, (x, y, z) = axis_angle((R0.T @ R1).tolist())
    s, c = math.sin(alpha * theta), 1.0 - math.cos(alpha * theta)
    return R0 @ np.array([[1.0 - c * (y * y + z * z), c * x * y - s * z, c * x * z + s * y],
                          [c * x * y + s * z, 1.0 - c * (x * x + z * z), c * y * z - s * x],
                          [c * x * z - s * y, c * y * z + s * x, 1.0 - c * (x * x + y * y)]])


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
       they were 30.5 degrees apart, and every frame was rejected for 5.3 s before the
       midpoint rule.) With projected corners (0.3 px, 300 seeds) the rule makes every
       first frame of two markers at 6 m straight on (90 % before) and of the board at 6 m
       and 20 degrees (94 % before) usable; the worst normal errors are 18 and 20 degrees
       (18 and 4 before, of fewer frames). It changes no figure of ``bench_vision`` and no
       projected run. Measured before it (projected corners, 0.3 px, 200 seeds each): one
       marker at 6 m / 45 deg and at 4.75 m / 30 deg after a 4-marker start, 0 flips in
       2000 frames each (4 % rejected); first frames at 4.75 and 6 m, 0 / 20 / 45 deg:
       4 markers, 3, or 2 side by side 86-100 % accepted, none off by more than 20 deg; 2 one
       above the other 6-97 % accepted, 0-4.5 % off; one marker 9-69 % accepted, 2.5-8.5 %
       off.
    2. the distance-dependent low-pass (Sec. III): gain (weight of the new pose) 1 up to
       ``no_filter_below_m`` (the paper's 2.5 m), falling linearly to ``lowpass_gain_far`` at
       ``lowpass_far_m`` and constant beyond; positions blend linearly, rotations along the
       geodesic (slerp).
    A memory older than ``history_timeout_s`` is forgotten (the moving averages and the
    low-pass restart from the new measurement).

    Default "board", measured with ``dt2c_drake.commands.bench_vision`` (848 x 480, one
    frame, medians per case): position error 0.06-1.02 % of the distance against 0.09-1.34 %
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
        self._K = _K(info)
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


# --------------------------------------------------------------------------- systems

@dataclasses.dataclass
class _Pending:
    """Frames captured but not yet output (latency): (capture time, corners)."""

    frames: list[tuple[float, dict[int, np.ndarray]]] = dataclasses.field(default_factory=list)

    def copy(self) -> "_Pending":
        return _Pending(list(self.frames))  # a pending frame is never modified: the list only

    def __deepcopy__(self, memo: dict) -> "_Pending":
        return self.copy()  # Drake deep-copies abstract state at every camera-rate event


class _TargetSensing(LeafSystem):
    """Shared by both camera modes: the camera-rate periodic event captures a frame's corners
    (subclass ``_capture``), delays it by ``latency_s``, runs the estimator and writes the
    outputs. A frame is released at capture time + latency: by the capture event itself when
    the latency is a whole number of frame periods (0 included), else by a second periodic
    event of the same period at the offset ``release_offset_s`` (the latency modulo the
    period), where a consumer that fuses each frame at its release (the Kalman predictor)
    puts its own event.

    Outputs (state reads): ``X_CT`` (RigidTransform), ``valid`` (1.0 if the last output
    frame gave a pose, else 0.0), ``measurement_time`` (capture time of the last valid pose;
    -inf before the first), ``num_markers`` (markers used in the last frame). With no marker
    in a frame, ``valid`` and ``num_markers`` go to 0 and the last pose and its time are held.
    A dropped frame (projected mode) changes nothing.
    """

    def __init__(self, camera: CameraConfig, detector: DetectorConfig,
                 layout: MarkerLayout | None) -> None:
        super().__init__()
        camera.validate()
        detector.validate()
        self._info = camera_info(camera)
        self._period_s = camera.period_s
        self._latency_s = detector.latency_s
        self._estimator = MarkerPoseEstimator(self._info, layout, detector)
        self._estimator_state = self.DeclareAbstractState(
            AbstractValue.Make(self._estimator.new_state()))
        self._pending_state = self.DeclareAbstractState(AbstractValue.Make(_Pending()))
        self._X_CT_state = self.DeclareAbstractState(AbstractValue.Make(RigidTransform()))
        self._valid_state = self.DeclareDiscreteState([0.0])
        self._time_state = self.DeclareDiscreteState([-np.inf])
        self._num_state = self.DeclareDiscreteState([0.0])
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period_s, 0.0, self._update)
        offset = math.fmod(self._latency_s, self._period_s)
        self.release_offset_s = 0.0
        if _RELEASE_TOLERANCE_S < offset < self._period_s - _RELEASE_TOLERANCE_S:
            self.release_offset_s = offset
            self.DeclarePeriodicUnrestrictedUpdateEvent(self._period_s, offset,
                                                        self._release_update)
        self.X_CT = self.DeclareStateOutputPort("X_CT", self._X_CT_state)
        self.valid = self.DeclareStateOutputPort("valid", self._valid_state)
        self.measurement_time = self.DeclareStateOutputPort("measurement_time",
                                                            self._time_state)
        self.num_markers = self.DeclareStateOutputPort("num_markers", self._num_state)
        self._warned = False

    def bad_frame_count(self, context: Context) -> int:
        """Frames that could not be used (wrong image, non-finite ground truth)."""
        return context.get_abstract_state(self._estimator_state).get_value().bad_frames

    def _capture(self, context: Context, state: State, estimator_state: EstimatorState
                 ) -> dict[int, np.ndarray] | None:
        """This frame's corners ({} if none seen), or None if the frame is dropped (``state``:
        the update's, for a subclass's own state)."""
        raise NotImplementedError

    def _bad_frame(self, estimator_state: EstimatorState, t: float, why: str) -> None:
        estimator_state.bad_frames += 1
        if not self._warned:
            _log.warning("%s: unusable frame at t=%g (%s); counting them, logging once",
                         self.get_name(), t, why)
            self._warned = True

    def _update(self, context: Context, state: State) -> None:
        """The capture event: a frame, then the frames due."""
        self._step(context, state, capture=True)

    def _release_update(self, context: Context, state: State) -> None:
        """The release event (a latency off the frame period): the frames due."""
        self._step(context, state, capture=False)

    def _step(self, context: Context, state: State, capture: bool) -> None:
        """Captures a frame if ``capture``; releases the frames due at this time (captured
        at least ``latency_s`` ago)."""
        t = context.get_time()
        estimator_state = context.get_abstract_state(self._estimator_state).get_value().copy()
        pending = context.get_abstract_state(self._pending_state).get_value().copy()
        if capture:
            corners = self._capture(context, state, estimator_state)
            if corners is not None:
                pending.frames.append((t, corners))
        ready = [f for f in pending.frames
                 if f[0] + self._latency_s <= t + _RELEASE_TOLERANCE_S]
        pending.frames = pending.frames[len(ready):]
        for t_capture, frame_corners in ready:
            estimate = self._estimator.update(estimator_state, frame_corners, t_capture)
            if estimate is None:
                state.get_mutable_discrete_state(self._valid_state).SetAtIndex(0, 0.0)
                state.get_mutable_discrete_state(self._num_state).SetAtIndex(0, 0.0)
            else:
                state.get_mutable_abstract_state(self._X_CT_state).set_value(
                    estimate.X_CT())
                state.get_mutable_discrete_state(self._valid_state).SetAtIndex(0, 1.0)
                state.get_mutable_discrete_state(self._time_state).SetAtIndex(0, t_capture)
                state.get_mutable_discrete_state(self._num_state).SetAtIndex(
                    0, float(estimate.num_markers))
        state.get_mutable_abstract_state(self._estimator_state).set_value(estimator_state)
        state.get_mutable_abstract_state(self._pending_state).set_value(pending)


class MarkerDetector(_TargetSensing):
    """The detector on the rendered colour image, evaluated only in its camera-rate event.

    Inputs (ImageRgba8U, from :class:`dt2c_drake.camera.EyeInHandCamera`): ``color_image``,
    the whole frame; ``roi_image``, the region on the ``roi`` output (read only with
    ``detector.region_of_interest``). Extra output ``roi`` (4, state): where the next frame
    is looked at (a :class:`~dt2c_drake.camera.Roi` as [x0, y0, width, height]). With
    ``detector.region_of_interest``, a frame that follows one with every marker found is
    rendered and searched in
    the region around them only (:meth:`MarkerPoseEstimator.detection_roi`); if the region
    misses a marker, the whole frame is rendered and searched too, at the same instant, so
    the region never loses what the whole frame shows (it gives the whole frame's corners:
    ``tests/test_vision.py``). Otherwise every frame is the whole image. An image of the
    wrong size or unusable pixels counts as a frame with no marker. With
    ``camera.noise_sigma`` > 0 each frame gets seeded sensor noise (:class:`SensorNoise`):
    the renderer itself is noise-free, so this is what makes seeded runs differ."""

    def __init__(self, camera: CameraConfig, detector: DetectorConfig | None = None,
                 layout: MarkerLayout | None = None, seed: int = 0) -> None:
        super().__init__(camera, detector or vision_config().detector, layout)
        self._noise = (SensorNoise((camera.height, camera.width), camera.noise_sigma, seed)
                       if camera.noise_sigma > 0.0 else None)
        self._whole = Roi.whole(self._info)
        image = AbstractValue.Make(ImageRgba8U(camera.width, camera.height))
        self.color_image = self.DeclareAbstractInputPort("color_image", image)
        self.roi_image = self.DeclareAbstractInputPort("roi_image", image)
        self._roi_state = self.DeclareDiscreteState(self._whole.as_vector())
        self._counts_state = self.DeclareDiscreteState(2)  # see region_counts
        self.roi = self.DeclareStateOutputPort("roi", self._roi_state)

    def region_counts(self, context: Context) -> tuple[int, int]:
        """(frames searched in a region of interest, of them also searched whole because the
        region missed a marker)."""
        regions, wholes = context.get_discrete_state(self._counts_state).value().tolist()
        return int(regions), int(wholes)

    def _capture(self, context: Context, state: State, estimator_state: EstimatorState
                 ) -> dict[int, np.ndarray]:
        # The region stays the whole frame unless region_of_interest (then roi_image is read;
        # not roi_image.HasValue: that evaluates the port, i.e. renders).
        roi = Roi.from_vector(context.get_discrete_state(self._roi_state).value().tolist())
        frame = round(context.get_time() / self._period_s)
        corners: dict[int, np.ndarray] = {}
        try:
            if not roi.is_whole(self._info):
                corners = self._detect(self.roi_image.Eval(context).data, frame, roi)
                counts = state.get_mutable_discrete_state(self._counts_state)
                counts.SetAtIndex(0, counts.GetAtIndex(0) + 1.0)
                if len(corners) < len(self._estimator.layout.ids):  # a marker left the region
                    counts.SetAtIndex(1, counts.GetAtIndex(1) + 1.0)
                    roi = self._whole
            if roi.is_whole(self._info):
                corners = self._detect(self.color_image.Eval(context).data, frame, roi)
        except (ValueError, cv2.error) as exc:
            self._bad_frame(estimator_state, context.get_time(), str(exc))
            corners = {}
        if self._estimator.config.region_of_interest:
            state.get_mutable_discrete_state(self._roi_state).set_value(
                self._estimator.detection_roi(corners).as_vector())
        return corners

    def _detect(self, image: np.ndarray, frame: int, roi: Roi) -> dict[int, np.ndarray]:
        if self._noise is not None:
            image = self._noise(image, frame, roi)
        return self._estimator.detect_corners(image, RENDERED_PIXEL_OFFSET_PX, roi)


class ProjectedMarkerDetector(_TargetSensing):
    """The same estimator fed with marker corners projected from ground truth (inputs
    ``X_WC``, ``X_WT``, RigidTransforms) through the camera's intrinsics: a marker is seen
    only if entirely inside the image, in front of the camera, facing it, at least
    ``min_marker_side_px`` across and seen at most ``max_view_angle_deg`` aslant (the rendered
    detector's working limits, measured: ``data/vision.yaml``); corners get Gaussian noise
    (``pixel_noise_px``); a frame is dropped with ``drop_probability``. The noise of frame k
    (k = round(t / period)) is drawn from a generator seeded with (seed, k): reproducible,
    independent of context copies."""

    def __init__(self, camera: CameraConfig, projected: ProjectedCameraConfig | None = None,
                 detector: DetectorConfig | None = None,
                 layout: MarkerLayout | None = None) -> None:
        super().__init__(camera, detector or vision_config().detector, layout)
        self._projected = projected or vision_config().projected
        self._projected.validate()
        self.X_WC = self.DeclareAbstractInputPort("X_WC", AbstractValue.Make(RigidTransform()))
        self.X_WT = self.DeclareAbstractInputPort("X_WT", AbstractValue.Make(RigidTransform()))

    def _capture(self, context: Context, state: State, estimator_state: EstimatorState
                 ) -> dict[int, np.ndarray] | None:
        t = context.get_time()
        cfg = self._projected
        rng = np.random.default_rng([cfg.seed, round(t / self._period_s)])
        if rng.random() < cfg.drop_probability:
            return None
        X_CT = self.X_WC.Eval(context).inverse() @ self.X_WT.Eval(context)
        R_CT, p_CT = X_CT.rotation().matrix(), X_CT.translation()
        if not (np.all(np.isfinite(R_CT)) and np.all(np.isfinite(p_CT))):
            self._bad_frame(estimator_state, t, "non-finite ground-truth pose")
            return {}
        seen = sorted(visible_marker_corners(R_CT, p_CT, self._info, self._estimator.layout,
                                             cfg.min_marker_side_px,
                                             cfg.max_view_angle_deg).items())
        if not seen:
            return {}
        # One draw for all markers: the same numbers as one (4, 2) draw per marker in turn.
        noise = rng.normal(0.0, cfg.pixel_noise_px, (len(seen), 4, 2))
        return {k: uv + n for (k, uv), n in zip(seen, noise, strict=True)}


class TargetVisibility(LeafSystem):
    """Ground-truth visibility for the metrics: inputs ``X_WC``, ``X_WT``; outputs
    ``T_in_image`` (1: 1.0 / 0.0) and ``n_markers_visible`` (1). Computed when pulled
    (a few projections): connect it only to loggers running at their own rate."""

    def __init__(self, info: CameraInfo, layout: MarkerLayout | None = None) -> None:
        super().__init__()
        self._info = info
        self._layout = layout or marker_layout()
        self.X_WC = self.DeclareAbstractInputPort("X_WC", AbstractValue.Make(RigidTransform()))
        self.X_WT = self.DeclareAbstractInputPort("X_WT", AbstractValue.Make(RigidTransform()))
        self.T_in_image = self.DeclareVectorOutputPort(
            "T_in_image", 1, lambda c, out: out.SetAtIndex(0, float(self._calc(c)[0])))
        self.n_markers_visible = self.DeclareVectorOutputPort(
            "n_markers_visible", 1, lambda c, out: out.SetAtIndex(0, float(self._calc(c)[1])))

    def _calc(self, context: Context) -> tuple[bool, int]:
        return target_visibility(self.X_WC.Eval(context).inverse() @ self.X_WT.Eval(context),
                                 self._info, self._layout)


def add_target_sensing(builder: DiagramBuilder, mode: str, config: VisionConfig, *,
                       X_WC: OutputPort, X_WT: OutputPort,
                       plant: MultibodyPlant | None = None,
                       scene_graph: SceneGraph | None = None,
                       layout: MarkerLayout | None = None) -> _TargetSensing:
    """Adds the target sensing of camera ``mode`` ("rendered": camera + MarkerDetector, needs
    ``plant`` and ``scene_graph``; "projected": ProjectedMarkerDetector on the ground-truth
    ports ``X_WC``, ``X_WT``), named ``marker_detector``. Both have the same outputs."""
    if mode == "rendered":
        if plant is None or scene_graph is None:
            raise ValueError("add_target_sensing: the rendered camera needs plant and "
                             "scene_graph")
        camera = add_eye_in_hand_camera(builder, plant, scene_graph, config.camera)
        detector = builder.AddNamedSystem(DETECTOR_SYSTEM_NAME, MarkerDetector(
            config.camera, config.detector, layout, seed=config.projected.seed))
        builder.Connect(camera.color_image, detector.color_image)
        builder.Connect(camera.roi_image, detector.roi_image)
        builder.Connect(detector.roi, camera.roi)
    elif mode == "projected":
        detector = builder.AddNamedSystem(DETECTOR_SYSTEM_NAME, ProjectedMarkerDetector(
            config.camera, config.projected, config.detector, layout))
        builder.Connect(X_WC, detector.X_WC)
        builder.Connect(X_WT, detector.X_WT)
    else:
        raise ValueError(f"add_target_sensing: mode must be one of {CAMERA_MODES}, got "
                         f"{mode!r}")
    return detector

