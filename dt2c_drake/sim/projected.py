"""The projected-camera mode: the detector's estimator fed with marker corners projected from
ground truth (:class:`ProjectedMarkerDetector`), and ground-truth visibility for the metrics
(:class:`TargetVisibility`).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import (
    Context,
    LeafSystem,
    State,
)
from pydrake.systems.sensors import CameraInfo

from dt2c_drake.markers import MarkerLayout, marker_layout
from dt2c_drake.perception.camera_model import CameraConfig
from dt2c_drake.perception.config import DetectorConfig, ProjectedCameraConfig, vision_config
from dt2c_drake.perception.detector import FrameFaultModel, TargetSensing
from dt2c_drake.perception.pose import EstimatorState
from dt2c_drake.perception.projection import target_visibility, visible_marker_corners


class ProjectedMarkerDetector(TargetSensing):
    """The same estimator fed with marker corners projected from ground truth (inputs
    ``X_WC``, ``X_WT``, RigidTransforms) through the camera's intrinsics: a marker is seen
    only if entirely inside the image, in front of the camera, facing it, at least
    ``min_marker_side_px`` across and seen at most ``max_view_angle_deg`` aslant (the rendered
    detector's working limits, measured: ``data/vision.yaml``); corners get Gaussian noise
    (``pixel_noise_px``); a frame is dropped with ``drop_probability``. The noise of frame k
    (k = round(t / period)) is drawn from a generator seeded with (seed, k): reproducible,
    independent of context copies. ``faults``: :class:`TargetSensing`."""

    def __init__(self, camera: CameraConfig, projected: ProjectedCameraConfig | None = None,
                 detector: DetectorConfig | None = None,
                 layout: MarkerLayout | None = None,
                 faults: FrameFaultModel | None = None) -> None:
        super().__init__(camera, detector or vision_config().detector, layout, faults)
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
