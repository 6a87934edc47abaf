"""The rendered camera's sensor noise: seeded Gaussian noise on the grey levels."""

import cv2
import numpy as np

from dt2c_drake.perception.camera_model import CameraConfig, Roi
from dt2c_drake.perception.corners import to_gray


class SensorNoise:
    """Seeded Gaussian sensor noise of ``sigma`` grey levels for images of ``shape`` (H, W):
    ``noise(image, frame)`` is the image in grey levels plus frame ``frame``'s noise, clipped
    to uint8 (reproducible: a function of (seed, frame) only).

    Drawing 848 x 480 normal samples costs about 1.1 ms a frame (cv2.randn; numpy's normal
    5 ms); instead ``bank_size`` larger fields are drawn once (seeded) and each frame takes
    one of them at an offset of up to ``2 margin`` pixels both ways, chosen from (seed,
    frame): a view, added with saturation (measured: 0.3 ms on a grey frame, 0.65 ms from the
    rendered RGBA frame with its grey conversion, 0.85 ms in the simulation loop; a fresh
    draw costs the 1.1 ms above on top). Two frames share a pixel's noise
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
        gray = to_gray(image)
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


def sensor_noise(camera: CameraConfig, seed: int) -> SensorNoise | None:
    """The rendered camera's sensor noise of ``camera.noise_sigma`` grey levels, seeded with
    ``seed``; None without noise."""
    if camera.noise_sigma <= 0.0:
        return None
    return SensorNoise((camera.height, camera.width), camera.noise_sigma, seed)
