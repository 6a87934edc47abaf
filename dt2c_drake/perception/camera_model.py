"""What the detector knows of the camera: its configuration, its intrinsics (the one place
they are computed, :func:`camera_info`) and a region of interest of its image (:class:`Roi`).

The camera frame {C} is x right, y down, z forward: Drake's render cameras' and OpenCV's
convention.
"""

import dataclasses
import math

from pydrake.systems.sensors import CameraInfo

from dt2c_drake.config import ConfigError

RENDERERS = ("vtk", "gl")


# Drake's renderers image pixel (i, j) along the ray through the OpenCV pixel coordinate
# (i + 0.5, j + 0.5) of camera_info()'s intrinsics (measured, both renderers: rendered
# marker edges sit 0.5 px up-left of their projections, at every distance, both axes, mean
# over 12 poses -0.47 / -0.52 px with VTK, -0.47 / -0.52 px with GL; fitted scale 1.000).
# The rendered-image detector adds this to the detected corners.
RENDERED_PIXEL_OFFSET_PX = 0.5


@dataclasses.dataclass
class CameraConfig:
    """Resolution, horizontal field of view, frame rate and clipping of the colour camera.

    The project's values are in ``dt2c_drake/data/vision.yaml`` (``vision_config().camera``
    in :mod:`dt2c_drake.perception`); the NaN / zero defaults make a missing value fail loudly.
    """

    width: int = 0
    height: int = 0
    fov_x_deg: float = math.nan  # horizontal field of view
    rate_hz: float = math.nan
    near_m: float = math.nan
    far_m: float = math.nan
    # Rendered camera: sigma of the Gaussian sensor noise added to each grey level (0: none).
    noise_sigma: float = 0.0
    renderer: str = dataclasses.field(default="vtk", metadata={"choices": RENDERERS})

    def validate(self, source: str = "camera") -> None:
        if self.width <= 0 or self.height <= 0:
            raise ConfigError(f"{source}: width and height must be positive, got "
                              f"{self.width} x {self.height}")
        if not 0.0 < self.fov_x_deg < 180.0:
            raise ConfigError(f"{source}: fov_x_deg must be in (0, 180), got {self.fov_x_deg}")
        if not self.rate_hz > 0.0:
            raise ConfigError(f"{source}: rate_hz must be positive, got {self.rate_hz}")
        if not self.noise_sigma >= 0.0:
            raise ConfigError(f"{source}: noise_sigma must be >= 0, got {self.noise_sigma}")
        if self.renderer not in RENDERERS:
            raise ConfigError(f"{source}: renderer must be one of {list(RENDERERS)}, got "
                              f"{self.renderer!r}")
        if not 0.0 < self.near_m < self.far_m:
            raise ConfigError(f"{source}: need 0 < near_m < far_m, got near_m {self.near_m}, "
                              f"far_m {self.far_m}")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


def fov_y_rad(config: CameraConfig) -> float:
    """The vertical field of view (CameraInfo takes it) of square pixels with ``fov_x_deg``."""
    return 2.0 * math.atan(math.tan(math.radians(config.fov_x_deg) / 2.0)
                           * config.height / config.width)


def camera_info(config: CameraConfig) -> CameraInfo:
    """The camera's intrinsics: fx = fy = (width / 2) / tan(fov_x / 2), principal point at
    ((w - 1) / 2, (h - 1) / 2), no distortion (Drake's CameraInfo convention)."""
    config.validate()
    return CameraInfo(config.width, config.height, fov_y_rad(config))


# The scene's one light, for both renderers: a white point light at the camera's centre with no
# fall-off, so that a matte surface is shaded by the cosine of the angle between its normal and
# its line of sight to the camera, wherever it is in the image. Drake's default light is
# directional along the camera's z axis: it shades by the angle to the optical axis instead,
# and a board away from the image centre turned dark (seen at 60 deg from 0.77 m off the axis
# at 2.6 m: its angle to the axis 76.5 deg, 60 grey levels against 128 on the axis; two markers
# found, none at 65 deg; with this light 128 levels and four markers, as on the axis; measured).


@dataclasses.dataclass(frozen=True)
class Roi:
    """A region of interest of the image: the pixels [x0, x0 + width) x [y0, y0 + height)."""

    x0: int
    y0: int
    width: int
    height: int

    @classmethod
    def whole(cls, info: CameraInfo) -> "Roi":
        return cls(0, 0, info.width(), info.height())

    @classmethod
    def around(cls, u_min: float, v_min: float, u_max: float, v_max: float,
               info: CameraInfo) -> "Roi":
        """The smallest region of ``info``'s image that contains the pixel box [u_min, u_max]
        x [v_min, v_max] (clipped to the image) and, strictly inside, the principal point
        (Drake's cameras need it there)."""
        cx, cy = info.center_x(), info.center_y()
        x0 = max(0, min(math.floor(u_min), math.ceil(cx) - 1))
        y0 = max(0, min(math.floor(v_min), math.ceil(cy) - 1))
        x1 = min(info.width(), max(math.ceil(u_max) + 1, math.floor(cx) + 1))
        y1 = min(info.height(), max(math.ceil(v_max) + 1, math.floor(cy) + 1))
        return cls(x0, y0, x1 - x0, y1 - y0)

    def is_whole(self, info: CameraInfo) -> bool:
        return self == Roi.whole(info)

    def fits(self, width: int, height: int) -> bool:
        """Non-empty and inside a ``width`` x ``height`` image."""
        return (self.x0 >= 0 and self.y0 >= 0 and self.width > 0 and self.height > 0
                and self.x0 + self.width <= width and self.y0 + self.height <= height)

    def as_vector(self) -> list[float]:
        return [float(self.x0), float(self.y0), float(self.width), float(self.height)]

    @classmethod
    def from_vector(cls, v: list[float]) -> "Roi":
        x0, y0, width, height = (round(x) for x in v)
        return cls(x0, y0, width, height)


def region_camera_info(info: CameraInfo, roi: Roi) -> CameraInfo:
    """The intrinsics of the camera ``info`` that images only the region ``roi`` of its
    frame: the same focal lengths, the principal point moved by (-x0, -y0). Raises
    ValueError if the region is not inside the image or does not contain the principal
    point strictly (Drake's cameras need it inside their image)."""
    cx, cy = info.center_x() - roi.x0, info.center_y() - roi.y0
    if not roi.fits(info.width(), info.height()):
        raise ValueError(f"roi {roi} is not inside the {info.width()} x {info.height()} image")
    if not (0.0 < cx < roi.width and 0.0 < cy < roi.height):
        raise ValueError(f"roi {roi} does not contain the principal point "
                         f"({info.center_x()}, {info.center_y()}) strictly")
    return CameraInfo(roi.width, roi.height, info.focal_x(), info.focal_y(), cx, cy)
