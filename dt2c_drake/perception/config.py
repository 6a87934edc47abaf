"""The detector's and the projected camera's tuning (ours, not the paper's): values and reasons
in ``dt2c_drake/data/vision.yaml`` (:func:`vision_config`).
"""

import copy
import dataclasses
import functools
import math
from pathlib import Path

from dt2c_drake.config import ConfigError, load_typed
from dt2c_drake.params import paper_params
from dt2c_drake.perception.camera_model import CameraConfig
from dt2c_drake.perception.corners import ROI_MIN_MARGIN_PX

VISION_CONFIG_FILE = Path(__file__).parents[1] / "data" / "vision.yaml"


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
