"""ArUco corner detection on a grey image (Sec. III's first step): :class:`CornerDetector`."""

import cv2
import numpy as np

from dt2c_drake.markers import MarkerLayout

# Around a marker the detector reads the pixels within ArUco's largest adaptive-threshold
# window (23 px: 11 px each way), its minimum distance to the image border (3 px) and the
# edge fit's profiles (2 px outside the marker): a region of interest's margin must be at
# least this, or the region's edge would change what is read. With the default margins the
# corners are the whole frame's to float32 rounding (``dt2c bench vision``).
ROI_MIN_MARGIN_PX = 16.0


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
        gray = to_gray(image)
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


def to_gray(image: np.ndarray) -> np.ndarray:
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
