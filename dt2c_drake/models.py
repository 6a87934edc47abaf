"""The robot and target models, and the frames the stages talk about.

Frames (Drake monogram notation; see the paper's Fig. 1):
- {W} world; {B} ``BASE_FRAME``, the RB-KAIROS chassis; {E} ``FLANGE_FRAME``, the UR5e tool
  flange; {C} ``CAMERA_FRAME``, the camera's optical frame (x right, y down, z out of the
  lens), rigidly fixed to {E}; {T} ``TARGET_FRAME``, the centre of the marker rectangle.

Robot generalized positions (9, in this order): world-frame virtual base joints x, y, yaw,
then the six UR5e joints; velocities likewise (world-frame rates of the base joints).
"""

import functools
import math
import xml.etree.ElementTree as ET

import numpy as np
from pydrake.geometry import GeometryInstance, Mesh
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from dt2c_drake.markers import MODELS_DIR, MarkerLayout, marker_layout, marker_meshes

ROBOT_SDF = MODELS_DIR / "rb_kairos_ur5e" / "rb_kairos_ur5e.sdf"
TARGET_SDF = MODELS_DIR / "husky_target" / "husky_target.sdf"

BASE_FRAME = "base_link"
FLANGE_FRAME = "ur_flange"
CAMERA_FRAME = "camera_optical"
UR_BASE_FRAME = "ur_base_link"
TARGET_BODY = "husky_base"
TARGET_FRAME = "target_T"

BASE_JOINTS = ("base_x", "base_y", "base_yaw")
ARM_JOINTS = ("ur_shoulder_pan", "ur_shoulder_lift", "ur_elbow",
              "ur_wrist_1", "ur_wrist_2", "ur_wrist_3")
TARGET_JOINTS = ("target_x", "target_y", "target_yaw")

N_BASE = len(BASE_JOINTS)
N_ARM = len(ARM_JOINTS)
N = N_BASE + N_ARM  # the paper's n = n_b + n_a = 9
BASE_YAW = BASE_JOINTS.index("base_yaw")  # index of the base's yaw in q (and qdot)

# The camera-forward arm configuration the scenarios start from: optical axis along +x of
# {B}, image y down, camera about 1.0 m high (found by least squares on this model).
ARM_HOME = (-0.27, -1.356, 1.402, -0.046, 1.301, 0.0)

# Where the marker board stands on the vehicle: {T}'s position [x, z] in {V} (its rear face's
# centre; y = 0, the axes as the model's); None: the model's, on its mast.
Board = tuple[float, float] | list[float] | None

# Markers sit this far in front of the board so that their faces never z-fight with it.
_MARKER_STANDOFF_M = 5e-4


def _parse(plant: MultibodyPlant, root: ET.Element, collision: bool,
           prefix: str | None = None, visual: bool = True) -> ModelInstanceIndex:
    """Adds the one model of the SDF ``root``; without its ``<collision>`` elements if not
    ``collision``, nor its ``<visual>`` ones if not ``visual`` (the models reference no
    files, so the text parses from a string)."""
    parser = Parser(plant, prefix) if prefix else Parser(plant)
    dropped = [tag for tag, kept in (("collision", collision), ("visual", visual)) if not kept]
    for link in root.iter("link"):
        for element in [e for tag in dropped for e in link.findall(tag)]:
            link.remove(element)
    (instance,) = parser.AddModelsFromString(ET.tostring(root, encoding="unicode"), "sdf")
    return instance


def _pose(element: ET.Element) -> np.ndarray:
    return np.array(element.find("pose").text.split(), dtype=float)


def _box(link: ET.Element, tag: str, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(centre, size) in the link's frame of its ``tag`` element ``name``, a box."""
    element = next(e for e in link.findall(tag) if e.get("name") == name)
    return _pose(element)[:3], np.array(element.find("geometry/box/size").text.split(),
                                        dtype=float)


def _target_root(board: Board) -> ET.Element:
    """The target's SDF, its marker board moved so that {T} is at ``board`` in {V} (its
    mast, which holds the board at the model's place, left out); None: the model's."""
    root = ET.parse(TARGET_SDF).getroot()
    if board is None:
        return root
    x_VT, z_VT = board
    link = next(e for e in root.iter("link") if e.get("name") == TARGET_BODY)
    thickness = _box(link, "collision", "board")[1][0]
    for element in link:
        if element.get("name") == "board":  # its visual and its collision box
            element.find("pose").text = f"{x_VT + thickness / 2} 0 {z_VT} 0 0 0"
    link.remove(next(e for e in link.findall("visual") if e.get("name") == "mast"))
    frame = next(e for e in root.iter("frame") if e.get("name") == TARGET_FRAME)
    rpy = frame.find("pose").text.split()[3:]
    frame.find("pose").text = " ".join([str(x_VT), "0", str(z_VT), *rpy])
    return root


def board_mount_error(board: Board) -> str | None:
    """Why the board cannot stand at ``board`` ({T} at [x, z] in {V}), or None: it must lie
    above the ground and clear of the vehicle's chassis box (its collision box, which holds
    every visual of the vehicle)."""
    if board is None:
        return None
    if len(board) != 2:
        return f"expected [x, z] of the board's centre in the vehicle's frame, got {board}"
    link = next(e for e in _target_root(board).iter("link") if e.get("name") == TARGET_BODY)
    board_centre, board_size = _box(link, "collision", "board")
    chassis_centre, chassis_size = _box(link, "collision", "chassis")
    if board_centre[2] - board_size[2] / 2 < 0.0:
        return f"the board ({board_size[2]} m high) reaches below the ground at z = {board[1]}"
    gap = np.abs(board_centre - chassis_centre) - (board_size + chassis_size) / 2
    if np.all(gap < 0.0):
        return (f"the board at {list(board)} overlaps the vehicle's chassis box "
                f"({chassis_size.tolist()} m at {chassis_centre.tolist()})")
    return None


def add_robot(plant: MultibodyPlant, collision: bool = True, visual: bool = True
              ) -> ModelInstanceIndex:
    """Adds the RB-KAIROS + UR5e + camera model; its joints are in the documented order.
    ``collision`` False: no collision geometry (see :func:`dt2c_drake.sim.plant.add_station`);
    ``visual`` False: no visual geometry (a model for geometric queries only)."""
    return _parse(plant, ET.parse(ROBOT_SDF).getroot(), collision, visual=visual)


def add_target(plant: MultibodyPlant, layout: MarkerLayout | None = None,
               collision: bool = True, visual: bool = True, board: Board = None
               ) -> ModelInstanceIndex:
    """Adds the Husky-sized target vehicle and its textured ArUco markers from ``layout``
    (``visual`` False: neither its visual geometry nor the markers), its board where
    ``board`` puts it (:data:`Board`)."""
    target = _parse(plant, _target_root(board), collision, "target", visual)
    if not visual:
        return target
    layout = layout or marker_layout()
    body = plant.GetBodyByName(TARGET_BODY, target)
    X_BT = plant.GetFrameByName(TARGET_FRAME, target).GetFixedPoseInBodyFrame()
    for marker_id, mesh in marker_meshes(layout).items():
        X_TM = RigidTransform(layout.p_TM(marker_id) + np.array([0.0, 0.0, _MARKER_STANDOFF_M]))
        plant.RegisterVisualGeometry(
            body, GeometryInstance(X_BT @ X_TM, Mesh(str(mesh)), f"aruco_{marker_id}"))
    return target


def joint_position_limits(plant: MultibodyPlant, robot: ModelInstanceIndex
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper position limits of the robot's 9 joints (base: +-inf)."""
    lower, upper = [], []
    for name in BASE_JOINTS + ARM_JOINTS:
        joint = plant.GetJointByName(name, robot)
        lower.append(joint.position_lower_limits()[0])
        upper.append(joint.position_upper_limits()[0])
    return np.array(lower), np.array(upper)


def make_robot_kinematics_plant() -> tuple[MultibodyPlant, ModelInstanceIndex]:
    """A finalized continuous-time plant of the robot alone, for controller-side kinematics
    (Jacobians, Hessians, frame poses). Its positions/velocities are the robot's 9."""
    plant = MultibodyPlant(0.0)
    robot = add_robot(plant)
    plant.Finalize()
    return plant, robot


@functools.cache
def _X_TV(board: Board) -> tuple[tuple[float, ...], ...]:
    plant = MultibodyPlant(0.0)
    target = _parse(plant, _target_root(board), collision=False, prefix="target")
    X_VT = plant.GetFrameByName(TARGET_FRAME, target).GetFixedPoseInBodyFrame()
    return tuple(map(tuple, X_VT.inverse().GetAsMatrix4()))


def vehicle_in_board(board: Board = None) -> np.ndarray:
    """X_TV (4 x 4): the target vehicle's body frame {V} (``TARGET_BODY``) in {T}, the known
    geometry of the target (the frame ``target_T`` of its model, with its board where
    ``board`` puts it)."""
    return np.array(_X_TV(None if board is None else tuple(board)))


def vehicle_measurement(X_WT: np.ndarray, X_TV: np.ndarray) -> tuple[np.ndarray, float]:
    """(z = [x, y, psi] of {V}, the height of {V}) from the board's pose X_WT and the
    vehicle's known X_TV (4 x 4 each): X_WV = X_WT X_TV, psi the heading of V's x axis."""
    X_WV = X_WT @ X_TV
    return (np.array([X_WV[0, 3], X_WV[1, 3], math.atan2(X_WV[1, 0], X_WV[0, 0])]),
            float(X_WV[2, 3]))


def on_vehicle(X_TF: np.ndarray, board: Board = None
               ) -> tuple[list[list[float]], list[float]]:
    """(R_VF as rows, p_VF) of a frame {F} given in the board's frame {T} (4 x 4), on the
    vehicle: X_VF = X_VT X_TF (the form :func:`~dt2c_drake.estimation.imm.frame_on_vehicle`
    takes)."""
    X_VF = np.linalg.inv(vehicle_in_board(board)) @ X_TF
    return X_VF[:3, :3].tolist(), X_VF[:3, 3].tolist()
