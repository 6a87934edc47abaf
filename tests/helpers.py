"""Plain helpers shared by the test files (fixtures are in ``conftest.py``): camera
orientations, a synthetic run log of the runner's format, short per-run records, and the
detector's estimate on a system's measurement inputs."""

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix

from dt2c_drake.analysis.metrics import RunErrors
from dt2c_drake.estimation.measurement import measured_pose_error
from dt2c_drake.params import paper_params

# Camera looking horizontally along world +x: z_C = x_W, x_C = -y_W (right), y_C = -z_W (down).
R_LOOK_X = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def rot_x(a: float) -> np.ndarray:
    """The rotation by ``a`` [rad] about x (Drake's RotationMatrix)."""
    return RotationMatrix.MakeXRotation(a).matrix()


def rot_y(a: float) -> np.ndarray:
    """The rotation by ``a`` [rad] about y (Drake's RotationMatrix)."""
    return RotationMatrix.MakeYRotation(a).matrix()


def rot_z(a: float) -> np.ndarray:
    """The rotation by ``a`` [rad] about z (Drake's RotationMatrix)."""
    return RotationMatrix.MakeZRotation(a).matrix()


def camera(heading_deg: float, elevation_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """R_WC of a camera whose optical axis has this heading and elevation, rolled about it."""
    return (rot_z(math.radians(heading_deg)) @ rot_y(-math.radians(elevation_deg)) @ R_LOOK_X
            @ rot_z(math.radians(roll_deg)))


def synthetic_log(t: np.ndarray, position_error: np.ndarray | None = None,
                  yaw_error_deg: np.ndarray | None = None,
                  detection_age_s: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """A run log of the runner's format with the given e_p* and yaw error (C* minus C).

    {C*} looks along +x from (0, 0, 1) while the target vehicle drives along x; {C} sits
    ``position_error`` behind it and is turned by -yaw_error about the vertical.
    """
    t = np.asarray(t, dtype=float)
    k = t.size
    e_p = np.zeros(k) if position_error is None else np.asarray(position_error, dtype=float)
    e_yaw = np.zeros(k) if yaw_error_deg is None else np.asarray(yaw_error_deg, dtype=float)
    p_WV = np.column_stack([0.5 * t, 0.1 * np.sin(t), np.zeros(k)])
    p_WCstar = p_WV + np.array([-0.7, 0.0, 1.0])
    p_WC = p_WCstar - np.column_stack([e_p, np.zeros(k), np.zeros(k)])
    return {
        "t": t,
        "p_WC": p_WC,
        "R_WC": np.stack([camera(-y) for y in e_yaw]),
        "p_WCstar": p_WCstar,
        "R_WCstar": np.repeat(camera(0.0)[None], k, axis=0),
        "p_WT": p_WV + np.array([0.0, 0.0, 1.0]),
        "p_WB": p_WC - np.array([0.6, 0.0, 1.0]),
        "p_WV": p_WV,
        "target_in_image": np.ones(k, dtype=bool),
        "markers_visible": np.full(k, 4),
        "detection_age_s": (np.full(k, 0.03) if detection_age_s is None
                            else np.asarray(detection_age_s, dtype=float)),
        "B_v_E": np.zeros((k, 6)),
        "velocity_command": np.zeros((k, 9)),
        "qp_failures": np.zeros(k, dtype=int),
    }


def record(t: np.ndarray, position: list[float], success: bool = True) -> RunErrors:
    """A run whose position error is given and whose angle errors are zero."""
    e = np.asarray(position, dtype=float)
    zeros = np.zeros_like(e)
    return RunErrors(t=t, errors={"position_m": e, "roll_deg": zeros, "pitch_deg": zeros,
                                  "yaw_deg": zeros}, success=success)


TS = np.arange(6.0)
RUN_A = [4.0, 2.0, 0.001, 0.0, 0.0, 0.0]   # settles at t = 2
RUN_B = [4.0, 3.0, 1.0, 0.001, 0.0, 0.0]   # settles at t = 3
RUN_FAILED = [4.0, 4.0, 4.0, 4.0, 4.0, 4.0]


def fix_target(system, context, X_CT: RigidTransform) -> None:
    """The detector's estimate ``X_CT`` on ``system``'s measurement inputs: the goal's pose
    error GoalMeasurement would give (the paper's X_TC*) and, where it reads it, X_CT."""
    goal = measured_pose_error(X_CT.GetAsMatrix4().tolist(),
                               paper_params().frames.X_TCstar().tolist())
    system.GetInputPort("goal").FixValue(context, AbstractValue.Make(goal))
    if system.HasInputPort("X_CT"):
        system.GetInputPort("X_CT").FixValue(context, X_CT)
