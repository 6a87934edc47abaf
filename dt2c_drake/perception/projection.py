"""Pinhole projection of the marker board: which markers a camera sees, their corners, their
viewing angles, and whether {T} is in the image (ground truth in, pixels out).
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.sensors import CameraInfo

from dt2c_drake.markers import MarkerLayout, marker_layout

# --------------------------------------------------------------------------- geometry

def intrinsic_matrix(info: CameraInfo) -> np.ndarray:
    return np.asarray(info.intrinsic_matrix(), dtype=float)


def project_points(R_CP: np.ndarray, p_CP: np.ndarray, points_P: np.ndarray,
                   info: CameraInfo) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2; OpenCV convention, pixel centres at integers) and depths
    (N,) of ``points_P`` (N, 3) in a frame P at pose (R_CP, p_CP) in {C}."""
    p_C = points_P @ R_CP.T + p_CP
    depth = p_C[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (p_C @ intrinsic_matrix(info).T)[:, :2] / depth[:, None]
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
        uv = (p_C @ intrinsic_matrix(info).T)[..., :2] / depth[..., None]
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
