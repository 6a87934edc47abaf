"""The detector's accuracy against ground truth, for one frame's estimate of {T} in {C}
(``dt2c bench vision``; the vision tests' bounds are in the same figures)."""

import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.sensors import CameraInfo

from dt2c_drake.markers import MarkerLayout
from dt2c_drake.perception.pose import MarkerPoseEstimator
from dt2c_drake.perception.projection import project_points


def estimate_errors(X_true: RigidTransform, R_CT: np.ndarray, p_CT: np.ndarray
                    ) -> tuple[float, float]:
    """(position error in % of the distance, orientation error in degrees) of the estimate
    (R_CT, p_CT) of the true X_CT."""
    distance = np.linalg.norm(X_true.translation())
    dp = np.linalg.norm(p_CT - X_true.translation())
    dR = X_true.rotation().InvertAndCompose(RotationMatrix(R_CT))
    return 100.0 * dp / distance, math.degrees(dR.ToAngleAxis().angle())


def corner_errors(X_true: RigidTransform, corners: dict[int, np.ndarray],
                  estimator: MarkerPoseEstimator) -> np.ndarray:
    """Detected minus ground-truth-projected corners (N x 2, px)."""
    R, p = X_true.rotation().matrix(), X_true.translation()
    return np.concatenate([c - project_points(R, p, estimator.layout.corners_T(k),
                                              estimator.info)[0]
                           for k, c in corners.items()] or [np.zeros((0, 2))])


def marker_sides_px(X_CT: RigidTransform, layout: MarkerLayout, info: CameraInfo
                    ) -> np.ndarray:
    """Every marker's shortest projected side (px, layout order) at the true X_CT."""
    R, p = X_CT.rotation().matrix(), X_CT.translation()
    return np.array([np.linalg.norm(uv - np.roll(uv, -1, axis=0), axis=1).min()
                     for uv in (project_points(R, p, layout.corners_T(m.id), info)[0]
                                for m in layout.markers)])
