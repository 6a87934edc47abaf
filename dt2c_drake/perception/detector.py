"""The detector's LeafSystems: the camera-rate event that captures a frame's corners, delays
them by the latency and runs the pose estimator (:class:`TargetSensing`), on the rendered
colour image (:class:`MarkerDetector`). Outputs ``X_CT``, ``valid``, ``measurement_time``,
``num_markers`` (state reads, camera rate), the same in both camera modes.
"""

import dataclasses
import logging
import math
from collections.abc import Callable
from typing import Protocol

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import (
    Context,
    LeafSystem,
    State,
)
from pydrake.systems.sensors import ImageRgba8U

from dt2c_drake.markers import MarkerLayout
from dt2c_drake.perception.camera_model import (
    RENDERED_PIXEL_OFFSET_PX,
    CameraConfig,
    Roi,
    camera_info,
)
from dt2c_drake.perception.config import DetectorConfig, vision_config
from dt2c_drake.perception.pose import EstimatorState, MarkerPoseEstimator, TargetEstimate

_log = logging.getLogger(__name__)


DETECTOR_SYSTEM_NAME = "marker_detector"


_RELEASE_TOLERANCE_S = 1e-9  # a frame due within this of an event is released by it


class FrameFaultModel(Protocol):
    """Faults acting on the frames (:class:`dt2c_drake.sim.faults.FrameFaults`)."""

    extra_latency_s: float

    def corrupt(self, t: float, corners: dict[int, np.ndarray] | None
                ) -> dict[int, np.ndarray] | None: ...

    def corrupt_pose(self, t_capture: float, R_CT: np.ndarray, p_CT: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray] | None: ...


# --------------------------------------------------------------------------- systems

@dataclasses.dataclass
class _Pending:
    """Frames captured but not yet output (latency): (capture time, corners)."""

    frames: list[tuple[float, dict[int, np.ndarray]]] = dataclasses.field(default_factory=list)

    def copy(self) -> "_Pending":
        return _Pending(list(self.frames))  # a pending frame is never modified: the list only

    def __deepcopy__(self, memo: dict) -> "_Pending":
        return self.copy()  # Drake deep-copies abstract state at every camera-rate event


class TargetSensing(LeafSystem):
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

    ``faults`` (simulated, :class:`~dt2c_drake.sim.faults.FrameFaults`): each captured
    frame's corners pass its ``corrupt`` (lost, hidden, noisy or non-finite corners), each
    released pose its ``corrupt_pose`` (outliers), and its ``extra_latency_s`` adds to the
    latency.
    """

    def __init__(self, camera: CameraConfig, detector: DetectorConfig,
                 layout: MarkerLayout | None, faults: FrameFaultModel | None = None) -> None:
        super().__init__()
        camera.validate()
        detector.validate()
        self._info = camera_info(camera)
        self._period_s = camera.period_s
        self._faults = faults
        self._latency_s = detector.latency_s + (faults.extra_latency_s if faults else 0.0)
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
            if self._faults is not None:
                corners = self._faults.corrupt(t, corners)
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
                    self._output_pose(estimate, t_capture))
                state.get_mutable_discrete_state(self._valid_state).SetAtIndex(0, 1.0)
                state.get_mutable_discrete_state(self._time_state).SetAtIndex(0, t_capture)
                state.get_mutable_discrete_state(self._num_state).SetAtIndex(
                    0, float(estimate.num_markers))
        state.get_mutable_abstract_state(self._estimator_state).set_value(estimator_state)
        state.get_mutable_abstract_state(self._pending_state).set_value(pending)

    def _output_pose(self, estimate: TargetEstimate, t_capture: float) -> RigidTransform:
        """The estimate's X_CT, or the fault's outlier that replaces it."""
        if self._faults is not None:
            wrong = self._faults.corrupt_pose(t_capture, estimate.R_CT, estimate.p_CT)
            if wrong is not None:
                return RigidTransform(RotationMatrix(wrong[0]), wrong[1])
        return estimate.X_CT()


# The rendered camera's noise, applied to each frame before detection: (image, frame index,
# region of the frame it shows) -> grey image.
ImageNoise = Callable[[np.ndarray, int, Roi], np.ndarray]


class MarkerDetector(TargetSensing):
    """The detector on the rendered colour image, evaluated only in its camera-rate event.

    Inputs (ImageRgba8U, from :class:`dt2c_drake.sim.camera.EyeInHandCamera`): ``color_image``,
    the whole frame; ``roi_image``, the region on the ``roi`` output (read only with
    ``detector.region_of_interest``). Extra output ``roi`` (4, state): where the next frame
    is looked at (a :class:`~dt2c_drake.perception.camera_model.Roi` as [x0, y0, width,
    height]). With
    ``detector.region_of_interest``, a frame that follows one with every marker found is
    rendered and searched in
    the region around them only (:meth:`MarkerPoseEstimator.detection_roi`); if the region
    misses a marker, the whole frame is rendered and searched too, at the same instant, so
    the region never loses what the whole frame shows (it gives the whole frame's corners:
    ``tests/test_vision.py``). Otherwise every frame is the whole image. An image of the
    wrong size or unusable pixels counts as a frame with no marker. With
    ``noise``, each frame is first passed through ``noise(image, frame, roi)``: the simulated
    camera's sensor noise (:class:`dt2c_drake.sim.noise.SensorNoise`; the renderer itself is
    noise-free, so this is what makes seeded runs differ)."""

    def __init__(self, camera: CameraConfig, detector: DetectorConfig | None = None,
                 layout: MarkerLayout | None = None, noise: ImageNoise | None = None,
                 faults: FrameFaultModel | None = None) -> None:
        super().__init__(camera, detector or vision_config().detector, layout, faults)
        self._noise = noise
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
