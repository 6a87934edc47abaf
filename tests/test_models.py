"""The robot and target models: structure, UR5e kinematics against an independent DH
implementation, frames, markers."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder

from dt2c_drake.markers import marker_layout, marker_meshes
from dt2c_drake.models import (
    ARM_HOME,
    ARM_JOINTS,
    BASE_JOINTS,
    CAMERA_FRAME,
    FLANGE_FRAME,
    TARGET_BODY,
    TARGET_FRAME,
    UR_BASE_FRAME,
    N,
    add_robot,
    add_target,
    board_mount_error,
    joint_position_limits,
    make_robot_kinematics_plant,
    vehicle_in_board,
)

# UR5e published DH parameters (Universal Robots), written here independently of the SDF.
UR5E_D = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996]
UR5E_A = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0]
UR5E_ALPHA = [np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0]


def dh_forward_kinematics(q: np.ndarray) -> np.ndarray:
    X = np.eye(4)
    for theta, d, a, alpha in zip(q, UR5E_D, UR5E_A, UR5E_ALPHA, strict=True):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        X = X @ np.array([[ct, -st * ca, st * sa, a * ct],
                          [st, ct * ca, -ct * sa, a * st],
                          [0.0, sa, ca, d],
                          [0.0, 0.0, 0.0, 1.0]])
    return X


def test_robot_has_the_papers_nine_velocities_in_order():
    plant, robot = make_robot_kinematics_plant()
    assert plant.num_positions() == N == 9
    assert plant.num_velocities() == 9
    for i, name in enumerate(BASE_JOINTS + ARM_JOINTS):
        assert plant.GetJointByName(name, robot).position_start() == i


def test_joint_limits_are_the_published_ones():
    plant, robot = make_robot_kinematics_plant()
    lower, upper = joint_position_limits(plant, robot)
    assert np.all(np.isinf(lower[:3])) and np.all(np.isinf(upper[:3]))
    np.testing.assert_allclose(upper[3:], [2 * np.pi, 2 * np.pi, np.pi, 2 * np.pi,
                                           2 * np.pi, 2 * np.pi], atol=1e-6)
    np.testing.assert_allclose(lower[3:], -upper[3:])


def test_ur5e_kinematics_match_dh_at_random_configurations():
    plant, robot = make_robot_kinematics_plant()
    context = plant.CreateDefaultContext()
    ur_base = plant.GetFrameByName(UR_BASE_FRAME, robot)
    flange = plant.GetFrameByName(FLANGE_FRAME, robot)
    rng = np.random.default_rng(7)
    for _ in range(25):
        q_arm = rng.uniform(-np.pi, np.pi, 6)
        base = rng.uniform(-5, 5, 3)
        plant.SetPositions(context, robot, np.concatenate([base, q_arm]))
        X = plant.CalcRelativeTransform(context, ur_base, flange).GetAsMatrix4()
        X_dh = dh_forward_kinematics(q_arm)
        assert np.abs(X[:3, 3] - X_dh[:3, 3]).max() < 1e-9
        assert np.abs(X[:3, :3] - X_dh[:3, :3]).max() < 1e-9


def test_arm_mass_is_the_published_one():
    plant, robot = make_robot_kinematics_plant()
    arm_bodies = [b for b in (plant.get_body(i) for i in plant.GetBodyIndices(robot))
                  if b.name().startswith("ur_")]
    # Published link masses (base, shoulder, upper arm, forearm, wrists 1-3), kg.
    published = [4.0, 3.761, 8.058, 2.846, 1.37, 1.3, 0.365]
    assert sorted(b.default_mass() for b in arm_bodies) == pytest.approx(sorted(published))


def test_camera_is_fixed_to_the_flange_looking_along_its_axis():
    plant, robot = make_robot_kinematics_plant()
    context = plant.CreateDefaultContext()
    flange = plant.GetFrameByName(FLANGE_FRAME, robot)
    camera = plant.GetFrameByName(CAMERA_FRAME, robot)
    X_EC = plant.CalcRelativeTransform(context, flange, camera)
    assert camera.body().index() == flange.body().index()
    # The optical axis is the flange's z axis; the lens is in front of the flange.
    np.testing.assert_allclose(X_EC.rotation().col(2), [0, 0, 1], atol=1e-12)
    assert X_EC.translation()[2] > 0


def test_home_configuration_looks_forward_with_y_down():
    plant, robot = make_robot_kinematics_plant()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, robot, [0, 0, 0, *ARM_HOME])
    X_WC = plant.CalcRelativeTransform(context, plant.world_frame(),
                                       plant.GetFrameByName(CAMERA_FRAME))
    R = X_WC.rotation().matrix()
    np.testing.assert_allclose(R[:, 2], [1, 0, 0], atol=2e-3)   # z forward
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=2e-3)  # y down
    assert X_WC.translation()[2] == pytest.approx(1.0, abs=0.01)


def test_target_frame_and_markers():
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
    add_robot(plant)
    target = add_target(plant)
    plant.Finalize()
    context = plant.CreateDefaultContext()
    X_WT = plant.GetFrameByName(TARGET_FRAME, target).CalcPoseInWorld(context)
    # {T}'s z axis points backwards out of the board, y up, x to the right seen from behind.
    np.testing.assert_allclose(X_WT.rotation().col(2), [-1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(X_WT.rotation().col(1), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(X_WT.rotation().col(0), [0, -1, 0], atol=1e-12)
    inspector = scene_graph.model_inspector()
    names = {inspector.GetName(g) for g in inspector.GetAllGeometryIds()}
    layout = marker_layout()
    for marker_id in layout.ids:
        assert any(n.endswith(f"aruco_{marker_id}") for n in names)
    assert isinstance(X_WT, RigidTransform)


@pytest.mark.parametrize("board", [None, (-0.53, 0.4), (0.1, 0.8)])
def test_the_board_its_frame_and_its_markers_stand_where_asked(board):
    from pydrake.geometry import Role
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
    target = add_target(plant, board=board)
    plant.Finalize()
    X_VT = plant.GetFrameByName(TARGET_FRAME, target).GetFixedPoseInBodyFrame()
    x, z = (-0.455, 0.95) if board is None else board
    np.testing.assert_allclose(X_VT.translation(), [x, 0.0, z], atol=1e-12)
    np.testing.assert_allclose(X_VT.GetAsMatrix4(), np.linalg.inv(vehicle_in_board(board)),
                               atol=1e-12)
    # the board's visual and collision boxes, its rear face on {T}; the markers on {T}
    inspector = scene_graph.model_inspector()
    body = plant.GetBodyByName(TARGET_BODY, target)
    frame_id = plant.GetBodyFrameIdOrThrow(body.index())
    poses = {(inspector.GetName(g).split("::")[-1], role): inspector.GetPoseInFrame(g)
             for role in (Role.kIllustration, Role.kProximity)
             for g in inspector.GetGeometries(frame_id, role)}
    for role in (Role.kIllustration, Role.kProximity):
        np.testing.assert_allclose(poses["board", role].translation(), [x + 0.005, 0.0, z],
                                   atol=1e-12)
    assert (("mast", Role.kIllustration) in poses) == (board is None)
    for marker_id in marker_layout().ids:
        p_TM = X_VT.inverse() @ poses[f"aruco_{marker_id}", Role.kIllustration].translation()
        assert p_TM[2] == pytest.approx(5e-4)  # on the board's face, in front of it


@pytest.mark.parametrize("board, problem", [
    (None, None), ((-0.455, 0.95), None), ((-0.53, 0.4), None), ((0.0, 0.76), None),
    ((-0.455, 0.5), "overlaps the vehicle's chassis box"), ((-0.505, 0.4), "overlaps"),
    ((-0.53, 0.29), "reaches below the ground"), ((1.0,), "expected [x, z]"),
])
def test_a_board_must_stand_clear_of_the_chassis_and_the_ground(board, problem):
    error = board_mount_error(board)
    assert error is None if problem is None else problem in error


def test_marker_layout_is_a_rectangle_on_the_board_and_textures_exist():
    layout = marker_layout()
    centres = np.array([layout.p_TM(i) for i in layout.ids])
    np.testing.assert_allclose(centres.mean(axis=0), 0.0, atol=1e-12)  # {T} at the centre
    xs, ys = np.unique(np.round(centres[:, 0], 9)), np.unique(np.round(centres[:, 1], 9))
    assert len(xs) == 2 and len(ys) == 2  # four corners of an axis-aligned rectangle
    corners = layout.corners_T(layout.ids[0])
    assert np.linalg.norm(corners[1] - corners[0]) == pytest.approx(layout.edge_m)
    for path in marker_meshes(layout).values():
        assert path.exists() and path.with_suffix(".png").exists()


def _model_summary(collision: bool, visual: bool = True) -> tuple:
    from pydrake.geometry import Role
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig

    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=1e-3),
                                           DiagramBuilder())
    robot = add_robot(plant, collision=collision, visual=visual)
    target = add_target(plant, collision=collision, visual=visual)
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    return (plant.num_collision_geometries(), len(inspector.GetAllGeometryIds(Role.kPerception)),
            plant.num_positions(robot), plant.num_positions(target),
            plant.CalcTotalMass(plant.CreateDefaultContext()))


def test_models_without_collision_geometry_are_otherwise_the_same():
    with_collision, without = _model_summary(True), _model_summary(False)
    assert with_collision[0] > 0 and without[0] == 0
    assert with_collision[1:] == without[1:]  # same visuals, joints and masses


def test_models_without_visual_geometry_keep_their_collision_geometry():
    """The collision model's variant (control/collision.py): no visuals, not even the markers,
    the same collision geometry, joints and masses."""
    with_visual, without = _model_summary(True), _model_summary(True, visual=False)
    assert with_visual[1] > 0 and without[1] == 0
    assert with_visual[0] == without[0] and with_visual[2:] == without[2:]
