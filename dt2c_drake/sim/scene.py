"""The rendered target in front of the eye-in-hand camera, for measuring the detector.

:class:`TargetScene` holds the robot (camera forward) and the target in a plant with the
rendered camera, places the target at a distance and viewing angle and renders one frame;
:func:`pose_errors`, :func:`corner_errors` and :func:`marker_sides_px` compare what the
detector finds with ground truth. ``dt2c bench vision`` and the tests measure with them.
"""

import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo

from dt2c_drake.markers import MarkerLayout
from dt2c_drake.models import ARM_HOME, CAMERA_FRAME, TARGET_FRAME, add_robot, add_target
from dt2c_drake.perception.camera_model import CameraConfig, Roi
from dt2c_drake.perception.pose import MarkerPoseEstimator
from dt2c_drake.perception.projection import project_points
from dt2c_drake.sim.camera import add_eye_in_hand_camera

# Camera-forward arm configuration: {C} about 1.0 m high looking along the base's +x.
Q_ARM_FORWARD = ARM_HOME


class TargetScene:
    """Robot (camera forward) and target in a plant with the rendered camera; places the
    target at a distance and angle in front of the camera and renders one frame.
    ``layout`` is what the renderer shows (drop markers from it to occlude them)."""

    def __init__(self, camera: CameraConfig, layout: MarkerLayout | None = None) -> None:
        builder = DiagramBuilder()
        self.plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
        self.robot = add_robot(self.plant)
        self.target = add_target(self.plant, layout)
        self.plant.Finalize()
        self.camera = add_eye_in_hand_camera(builder, self.plant, scene_graph, camera)
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self._plant_context = self.plant.GetMyContextFromRoot(self.context)
        self._camera_context = self.camera.GetMyContextFromRoot(self.context)
        self.plant.SetPositions(self._plant_context, self.robot,
                                np.r_[0.0, 0.0, 0.0, Q_ARM_FORWARD])
        self.X_WC = self.plant.GetFrameByName(CAMERA_FRAME).CalcPoseInWorld(self._plant_context)
        self._frame_T = self.plant.GetFrameByName(TARGET_FRAME)
        X_VT = self._frame_T.GetFixedPoseInBodyFrame()
        self._p_VT = X_VT.translation()

    def place(self, distance_m: float, angle_deg: float = 0.0, lateral_m: float = 0.0
              ) -> RigidTransform:
        """Puts {T} ``distance_m`` ahead of the camera (horizontally, at the board's height),
        ``lateral_m`` to the camera's left, the board turned by ``angle_deg`` about the
        vertical. Returns the true X_CT."""
        p_WC = self.X_WC.translation()
        forward = self.X_WC.rotation().matrix()[:, 2]
        forward = np.array([forward[0], forward[1], 0.0]) / math.hypot(forward[0], forward[1])
        left = np.array([-forward[1], forward[0], 0.0])
        p_WT = p_WC + distance_m * forward + lateral_m * left
        yaw = math.atan2(forward[1], forward[0]) + math.radians(angle_deg)
        p_WV = p_WT - RotationMatrix.MakeZRotation(yaw) @ self._p_VT
        self.plant.SetPositions(self._plant_context, self.target, [p_WV[0], p_WV[1], yaw])
        return self.X_WC.inverse() @ self._frame_T.CalcPoseInWorld(self._plant_context)

    def place_seen_at(self, distance_m: float, view_deg: float, lateral_m: float = 0.0
                      ) -> RigidTransform:
        """As :meth:`place`, the board turned so that it is seen at ``view_deg`` (the angle
        between its normal z_T and the line from {T} to the camera, in the horizontal plane;
        its sign: which way it is turned) also when off the optical axis."""
        return self.place(distance_m, view_deg + math.degrees(math.atan2(lateral_m, distance_m)),
                          lateral_m)

    def render(self, roi: Roi | None = None) -> np.ndarray:
        """The colour image (H x W x 4 uint8) at the current poses, or its region ``roi``
        (the camera's ``roi_image``)."""
        if roi is None:
            return self.camera.color_image.Eval(self._camera_context).data.copy()
        self.camera.roi.FixValue(self._camera_context, roi.as_vector())
        return self.camera.roi_image.Eval(self._camera_context).data.copy()


def pose_errors(X_true: RigidTransform, R_CT: np.ndarray, p_CT: np.ndarray
                ) -> tuple[float, float]:
    """(position error in % of the distance, orientation error in degrees)."""
    distance = np.linalg.norm(X_true.translation())
    dp = np.linalg.norm(p_CT - X_true.translation())
    dR = X_true.rotation().matrix().T @ R_CT
    angle = math.degrees(math.acos(np.clip((np.trace(dR) - 1.0) / 2.0, -1.0, 1.0)))
    return 100.0 * dp / distance, angle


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
