"""Collision avoidance (control/collision.py): the distance rows against finite differences,
the dampers' form, the QP never breaking them, and the run's clearances."""

import dataclasses
import math

import numpy as np
import pytest
from helpers import fix_target, rot_z
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from scipy.optimize import linprog

from dt2c_drake.control.collision import (
    _NULL_ROW,
    ARM_LINKS,
    GROUND_CARRIER,
    CollisionModel,
    DistancePair,
    damper_rows,
    distance_log,
)
from dt2c_drake.control.controller import (
    STATUS_STOPPED,
    WholeBodyController,
    along_heading,
    carried_target,
)
from dt2c_drake.control.detectability import velocity_damper
from dt2c_drake.control.kinematics import RobotKinematics
from dt2c_drake.control.qp import FastestRate
from dt2c_drake.control.wholebody import WholeBodyQp
from dt2c_drake.experiment import configure, run
from dt2c_drake.floatmath import rigid_inverse
from dt2c_drake.models import ARM_HOME, BASE_FRAME, TARGET_FRAME, N, vehicle_in_board
from dt2c_drake.params import CollisionParams, paper_params
from dt2c_drake.sim.plant import base_command_to_joint_rates
from dt2c_drake.sim.scenario import load_scenario

P = paper_params()
C = P.collision
EASING = P.whole_body_qp.damper_easing
MODEL = CollisionModel()


def _X_WT(vehicle_pose) -> np.ndarray:
    """{T} in {W} for the vehicle at [x, y, yaw] (the model's own frames)."""
    plant, context = MODEL.plant, MODEL.plant.CreateDefaultContext()
    plant.SetPositions(context, plant.GetModelInstanceByName("target::husky_target"),
                       vehicle_pose)
    return plant.GetFrameByName(TARGET_FRAME).CalcPoseInWorld(context).GetAsMatrix4()


def _q(base, arm) -> np.ndarray:
    return np.r_[base, arm]


def _near_board(base, arm, gap_m) -> np.ndarray:
    """The vehicle facing the robot along the base's heading, its board ``gap_m`` beyond the
    wrist's reach (roughly: about that far from the camera's link)."""
    MODEL.set_state(_q(base, arm), None)
    p_WC = MODEL.plant.GetFrameByName("camera_optical").CalcPoseInWorld(
        MODEL._plant_context).translation()
    yaw = base[2]
    along = np.array([math.cos(yaw), math.sin(yaw)])
    board_xy = p_WC[:2] + (0.1 + gap_m) * along
    centre = board_xy + 0.45 * along  # the board is 0.45 m behind the vehicle's centre
    return np.array([centre[0], centre[1], yaw])


def _near_board_state(seed: int, gap: float) -> tuple[np.ndarray, np.ndarray]:
    """(q, X_WT): a generic configuration (every joint off the start pose) drawn from
    ``seed``, the vehicle's board about ``gap`` beyond the wrist."""
    rng = np.random.default_rng(seed)
    arm = np.array(ARM_HOME) + rng.uniform(-0.3, 0.3, 6)
    base = np.array([0.4, -0.3, float(rng.uniform(-math.pi, math.pi))])
    return _q(base, arm), _X_WT(_near_board(base, arm, gap))


def _joint_direction(q: np.ndarray, i: int) -> np.ndarray:
    """The plant's joint rates (9) of a unit rate of qdot's i-th entry (base-frame
    convention) at ``q``."""
    qdot = np.zeros(N)
    qdot[i] = 1.0
    return np.array(base_command_to_joint_rates(qdot, float(q[2])))


def _witness(pair: DistancePair) -> tuple[np.ndarray, np.ndarray]:
    """The pair's closest points (p_WCa on the link, p_WCb on the obstacle) at the state set,
    from SceneGraph's query."""
    query = MODEL.plant.get_geometry_query_input_port().Eval(MODEL._plant_context)
    for raw in MODEL._signed_distances(1.0):
        A, B = MODEL._geometry[raw.id_A], MODEL._geometry[raw.id_B]
        if pair.part not in (A.name, B.name) or pair.link not in (A.link, B.link):
            continue
        p_WCa = query.GetPoseInWorld(raw.id_A).multiply(raw.p_ACa)
        p_WCb = query.GetPoseInWorld(raw.id_B).multiply(raw.p_BCb)
        if (A.link, B.name) == (pair.link, pair.part):
            return p_WCa, p_WCb
        if (B.link, A.name) == (pair.link, pair.part):
            return p_WCb, p_WCa
    raise AssertionError(f"pair {pair.link}-{pair.part} not found")


def _in_frame(p_W: np.ndarray, frame, to_world: bool = False) -> np.ndarray:
    """A point (3) of {W} in ``frame`` at the state set (``to_world``: from ``frame``)."""
    plant, world = MODEL.plant, MODEL.plant.world_frame()
    source, target = (frame, world) if to_world else (world, frame)
    return plant.CalcPointsPositions(MODEL._plant_context, source, p_W, target)[:, 0]


def _carried_gap(q: np.ndarray, X_WT: np.ndarray, pair: DistancePair, p_LCa: np.ndarray,
                 p_OCb: np.ndarray | None, p_WCb: np.ndarray) -> float:
    """n^T (p_Ca - p_Cb) at ``q``, the points carried by their bodies from where they were:
    ``p_LCa`` in the link's frame, ``p_OCb`` in the obstacle's carrier (None: the vehicle,
    static: ``p_WCb``)."""
    MODEL.set_state(q, X_WT)
    p_WCa = _in_frame(p_LCa, _frame(pair.link), to_world=True)
    if p_OCb is not None:
        p_WCb = _in_frame(p_OCb, _frame(_CARRIERS[pair.obstacle]), to_world=True)
    return float(pair.n @ (p_WCa - p_WCb))


_CARRIERS = {"base": BASE_FRAME, "ground": GROUND_CARRIER}  # the robot's obstacles' bodies


def _frame(body: str):
    return MODEL.plant.GetBodyByName(body).body_frame()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), gap=st.floats(0.02, 0.25))
def test_the_rows_are_the_closest_points_rates(seed, gap):
    """a qdot = n^T (v_Ca - v_Cb) exactly: against central differences of n^T (p_Ca - p_Cb)
    with the closest points carried by their bodies (the obstacle's too where it is on the
    robot), n held: the rows' kinematics, the base-frame convention included, to 1e-6."""
    q, X_WT = _near_board_state(seed, gap)
    MODEL.set_state(q, X_WT)
    h = 1e-6
    for pair in MODEL.pairs(0.5)[:3]:
        p_WCa, p_WCb = _witness(pair)
        p_LCa = _in_frame(p_WCa, _frame(pair.link))
        carrier = _CARRIERS.get(pair.obstacle)
        p_OCb = None if carrier is None else _in_frame(p_WCb, _frame(carrier))
        for i in range(N):
            v = _joint_direction(q, i)
            rate = (_carried_gap(q + h * v, X_WT, pair, p_LCa, p_OCb, p_WCb)
                    - _carried_gap(q - h * v, X_WT, pair, p_LCa, p_OCb, p_WCb)) / (2 * h)
            assert rate == pytest.approx(pair.a[i], abs=1e-6), (pair.link, pair.part, i)
        MODEL.set_state(q, X_WT)


def _drake_row(q: np.ndarray, pair: DistancePair) -> np.ndarray:
    """n^T (J_Ca - J_Cb) from Drake's translational Jacobians of the pair's closest points (the
    obstacle's only where it is on the robot), along each entry of qdot (base-frame
    convention, :func:`_joint_direction`): the rows' reference, independent of (C3)."""
    plant, context, world = MODEL.plant, MODEL._plant_context, MODEL.plant.world_frame()
    start = plant.GetJointByName("base_x", MODEL._robot).velocity_start()
    columns = slice(start, start + N)

    def jacobian(body: str, p_W: np.ndarray) -> np.ndarray:
        return plant.CalcJacobianTranslationalVelocity(
            context, JacobianWrtVariable.kV, _frame(body), _in_frame(p_W, _frame(body)), world,
            world)[:, columns]

    p_WCa, p_WCb = _witness(pair)
    J = jacobian(pair.link, p_WCa)
    if pair.obstacle in _CARRIERS:
        J = J - jacobian(_CARRIERS[pair.obstacle], p_WCb)
    return np.array([pair.n @ J @ _joint_direction(q, i) for i in range(N)])


def _any_state(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(q, vehicle [x, y, yaw]): any arm configuration and heading, the vehicle anywhere
    within 1.5 m of the base in x and y and at any yaw (overlaps included)."""
    rng = np.random.default_rng(seed)
    q = np.r_[rng.uniform(-3.0, 3.0, 2), rng.uniform(-math.pi, math.pi, 7)]
    return q, np.r_[q[:2] + rng.uniform(-1.5, 1.5, 2), rng.uniform(-math.pi, math.pi)]


def test_the_rows_are_drakes_point_jacobians_for_every_kind_of_pair():
    """(C3) from the kinematics' B_J_E equals n^T (J_Ca - J_Cb) from Drake's Jacobians of the
    points, to rounding, for each of the 18 (link, part) kinds (the chassis against the
    vehicle, the arm's links against the vehicle, the chassis and the ground), over random
    states and the model's own kinematics or the controller's."""
    kinematics = RobotKinematics()
    kinds = set()
    for seed in range(40):
        q, vehicle = _any_state(seed)
        MODEL.set_state(q, None, vehicle, kin=kinematics.compute(q) if seed % 2 else None)
        for pair in MODEL.pairs(1.0):  # _witness looks as far
            kinds.add((pair.link, pair.part))
            np.testing.assert_allclose(pair.a, _drake_row(q, pair), rtol=0.0, atol=1e-12,
                                       err_msg=f"{pair.link}-{pair.part}, seed {seed}")
    assert len(kinds) == 18


def _moved_pair(q: np.ndarray, X_WT: np.ndarray, pair: DistancePair) -> tuple[float, np.ndarray]:
    """The distance of ``pair``'s link and part at ``q`` and the closest point on the link, in
    the link's frame."""
    MODEL.set_state(q, X_WT)
    [same] = [p for p in MODEL.pairs(1.0) if (p.link, p.part) == (pair.link, pair.part)]
    return same.d, _in_frame(_witness(same)[0], _frame(pair.link))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), gap=st.floats(0.02, 0.25))
# a cylinder nearly along the board (its closest point ill-conditioned), and two where the
# distances' noise dominates differences at h = 1e-5
@example(seed=3608497591, gap=0.159)
@example(seed=2672239441, gap=0.070)
@example(seed=157224, gap=0.125)
def test_the_rows_are_the_distances_rates(seed, gap):
    """a qdot = d_dot, against central differences of the signed distance along each joint
    (h = 1e-4: the query's distances carry about 1e-7 m of noise), where the closest points
    are well defined: along a joint that moves the link's closest point over its surface
    faster than the joint itself (near-parallel faces: the point is ill-conditioned, e.g. a
    cylinder lying along the board), the row is the rate of the points the query gave,
    tested above. Where the closest points switch features (the one-sided differences
    disagree: a kink), the row lies between the one-sided rates."""
    q, X_WT = _near_board_state(seed, gap)
    MODEL.set_state(q, X_WT)
    h, tol = 1e-4, 5e-3
    for pair in MODEL.pairs(0.5)[:2]:
        _, p_LCa = _moved_pair(q, X_WT, pair)
        for i in range(N):
            v = _joint_direction(q, i)
            (d_plus, p_plus), (d_minus, p_minus) = (_moved_pair(q + h * v, X_WT, pair),
                                                    _moved_pair(q - h * v, X_WT, pair))
            if max(np.linalg.norm(p_plus - p_LCa), np.linalg.norm(p_minus - p_LCa)) > h:
                continue  # the closest point is ill-conditioned along this joint
            central = (d_plus - d_minus) / (2 * h)
            forward, backward = (d_plus - pair.d) / h, (pair.d - d_minus) / h
            if abs(forward - backward) <= tol:
                assert pair.a[i] == pytest.approx(central, abs=tol), (pair.link, i)
            else:
                assert min(forward, backward) - tol <= pair.a[i] <= max(forward, backward) + tol
        MODEL.set_state(q, X_WT)


def _pair(d: float, a=(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), obstacle="target"):
    return DistancePair("ur_wrist_3_link", obstacle, "board", d, np.array(a, dtype=float),
                        np.array([1.0, 0.0, 0.0]))


def test_the_dampers_form():
    A, u = np.zeros((C.max_rows, N)), np.zeros(C.max_rows)
    lower, upper = -np.ones(N), np.ones(N)
    pairs = [_pair(0.2), _pair(C.d_i + 0.01), _pair(C.d_s)]
    assert damper_rows(pairs, C, lower, upper, A, u, EASING) == 2  # the one beyond d_i: no row
    assert u[0] == pytest.approx(C.xi * (0.2 - C.d_s) / (C.d_i - C.d_s))
    assert np.array_equal(A[0], -pairs[0].a)
    assert u[1] == 0.0  # at d_s: no approach at all
    assert np.all(A[2:] == 0.0) and np.all(u[2:] == 1.0)  # inactive: 0 qdot <= 1
    # inside d_s the row asks for motion away, eased to a fraction of the fastest the box
    # allows
    damper_rows([_pair(-0.5)], C, lower, upper, A, u, EASING)
    assert u[0] == pytest.approx(-EASING)  # fastest: -1 (qdot_x = 1 away)
    # a target coming at 0.5 m/s along n: the bound is that much tighter, at the distance
    # look_ahead_s later; one beyond d_i now but not then gets a row
    damper_rows([_pair(0.2)], C, lower, upper, A, u, EASING, np.array([0.5, 0.0, 0.0]))
    later = 0.2 - C.look_ahead_s * 0.5
    assert u[0] == pytest.approx(C.xi * (later - C.d_s) / (C.d_i - C.d_s) - 0.5)
    assert damper_rows([_pair(C.d_i + 0.01)], C, lower, upper, A, u, EASING,
                       np.array([0.5, 0.0, 0.0])) == 1
    # one moving away is damped at its distance now
    damper_rows([_pair(0.2)], C, lower, upper, A, u, EASING, np.array([-0.5, 0.0, 0.0]))
    assert u[0] == pytest.approx(C.xi * (0.2 - C.d_s) / (C.d_i - C.d_s) + 0.5)
    # only the closest max_rows pairs
    many = [_pair(0.1 + 0.01 * k) for k in range(C.max_rows + 3)]
    assert damper_rows(many, C, lower, upper, A, u, EASING) == C.max_rows


@settings(max_examples=50, deadline=None)
@given(d=st.lists(st.floats(-0.1, 0.35), min_size=1, max_size=8),
       a=st.lists(st.floats(-1.0, 1.0), min_size=N, max_size=N),
       lower=st.lists(st.floats(-1.0, 0.0), min_size=N, max_size=N),
       upper=st.lists(st.floats(0.0, 1.0), min_size=N, max_size=N),
       excluded=st.sampled_from([None, *range(N)]))
# a box above zero along the row's only joint: its fastest rate is above a small bound
@example(d=[0.06], a=[-1.0] + [0.0] * (N - 1), lower=[-1.0] * N, upper=[1.0] * N, excluded=0)
def test_the_zero_in_box_shortcut_changes_no_row(d, a, lower, upper, excluded):
    """With ``zero_in_box`` (qdot = 0 in the box: a bound >= 0 is kept as it is) and
    without it, each row's bound is max(bound, easing x the box's fastest rate), for any
    box, zero in it or not (``excluded``: a joint whose range is moved above zero, as a
    joint-limit damper beyond rho_s moves it)."""
    lower, upper = np.array(lower), np.array(upper)
    if excluded is not None:
        lower[excluded], upper[excluded] = 0.5, 1.0
    pairs = [_pair(d_k, a) for d_k in d]
    expected = []
    for pair in pairs:
        bound = velocity_damper(pair.d, C.d_i, C.d_s, C.xi)
        if bound is None or (bound < 0.0 and not np.any(np.abs(pair.a) > _NULL_ROW)):
            continue
        fastest = np.minimum(-pair.a * lower, -pair.a * upper).sum()
        expected.append(max(bound, EASING * fastest))
    expected = expected[:C.max_rows]
    zero_in_box = bool(np.all(lower <= 0.0) and np.all(upper >= 0.0))
    for shortcut in {False, zero_in_box}:
        A, u = np.zeros((C.max_rows, N)), np.zeros(C.max_rows)
        k = damper_rows(pairs, C, lower, upper, A, u, EASING, zero_in_box=shortcut)
        assert k == len(expected)
        np.testing.assert_allclose(u[:k], expected, rtol=0.0, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(yaw=st.floats(-math.pi, math.pi), gap=st.floats(-0.05, 0.12),
       reference=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
       controller=st.sampled_from(("dt2c", "hmc", "vdt2c")))
def test_the_qp_never_breaks_a_collision_damper(yaw, gap, reference, controller):
    """Near the target's board, whatever the reference (even straight into it), the QP's
    solution keeps every damper: -d_dot <= xi (d - d_s) / (d_i - d_s), eased inside d_s."""
    qp = WholeBodyQp(controller, P, collision=C)
    base = np.array([0.0, 0.0, yaw])
    arm = np.array(ARM_HOME)
    X_WT = _X_WT(_near_board(base, arm, gap))
    q = _q(base, arm)
    kin = qp.kinematics.compute(q)
    X_CT = np.linalg.inv(kin.X_WC) @ X_WT
    solution = qp.step(q, np.asarray(reference), X_CT=X_CT, kin=kin)
    assert qp.collision_pairs, "no pair within d_i: the case tests nothing"
    n_det = qp.C.shape[0] - C.max_rows
    rows, bounds = qp.C[n_det:, :N], qp.u[n_det:]
    assert solution.ok
    assert np.all(rows @ solution.qdot[:N] <= bounds + 1e-5)


def _arm_near_the_chassis(seed: int) -> np.ndarray:
    """An arm configuration (6) with a link from the forearm on within 0.02-0.2 m of the
    chassis (and clear of the ground), drawn around the home pose from ``seed``."""
    rng = np.random.default_rng(seed)
    while True:
        arm = np.array(ARM_HOME) + rng.uniform(-1.5, 1.5, 6)
        MODEL.set_state(_q([0.0, 0.0, 0.0], arm), None)
        least = MODEL.closest()
        if 0.02 < least["base"] < 0.2 and least["ground"] > C.d_i:
            return arm


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1),
       reference=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
       controller=st.sampled_from(("dt2c", "hmc", "vdt2c")))
def test_the_qp_never_breaks_a_self_collision_damper(seed, reference, controller):
    """With the arm folded near the chassis, whatever the reference, plus 1 m/s of the flange
    toward the chassis along the closest pair's normal, the QP's solution keeps every damper
    between the arm and the chassis."""
    qp = WholeBodyQp(controller, P, collision=C)
    q = _q([0.0, 0.0, 0.0], _arm_near_the_chassis(seed))
    MODEL.set_state(q, None)
    [closest, *_] = [p for p in MODEL.pairs(C.d_i) if p.obstacle == "base"]
    B_v_E = np.asarray(reference)
    B_v_E[:3] -= closest.n  # {B} is {W} here
    solution = qp.step(q, B_v_E)  # no target known
    assert any(p.obstacle == "base" for p in qp.collision_pairs)
    n_det = qp.C.shape[0] - C.max_rows
    assert solution.ok
    assert np.all(qp.C[n_det:, :N] @ solution.qdot[:N] <= qp.u[n_det:] + 1e-5)


def _lost_target(gap_m: float, v_WT: list[float], collision: CollisionParams = C,
                 controller: str = "dt2c"):
    """A controller with the dampers that tracks the vehicle ``gap_m`` ahead (moving at
    ``v_WT``) for 0.01 s and then loses it (the servo stops); its robot stands still."""
    system = WholeBodyController(controller, collision=collision)
    context = system.CreateDefaultContext()
    base, arm = np.zeros(3), np.array(ARM_HOME)
    kin = RobotKinematics().compute(np.concatenate([_q(base, arm), np.zeros(N)]))
    system.GetInputPort("kinematics").FixValue(context, AbstractValue.Make(kin))
    system.GetInputPort("B_v_E").FixValue(context, np.zeros(6))
    X_CT = rigid_inverse(kin.X_WC) @ _X_WT(_near_board(base, arm, gap_m))
    fix_target(system, context, RigidTransform(X_CT))
    system.GetInputPort("v_WT").FixValue(context, v_WT)
    system.GetInputPort("measurement_time").FixValue(context, [0.0])  # captured at t = 0
    for name in ("valid", "tracking"):
        system.GetInputPort(name).FixValue(context, [1.0])
    simulator = Simulator(system, context)
    simulator.AdvanceTo(0.01)
    for name in ("valid", "tracking"):
        system.GetInputPort(name).FixValue(context, [0.0])
    return system, context, simulator


@pytest.mark.parametrize("controller", ("dt2c", "hmc", "vdt2c"))
def test_a_lost_target_driving_into_the_stopped_robot_is_given_way(controller):
    """The guard: once the servo has lost the target, the robot stays stopped until the
    vehicle, carried on at its last velocity, comes within d_i; then it backs away."""
    speed = 0.8  # m/s, toward the robot (which looks along +x of {W})
    system, context, simulator = _lost_target(0.15, [-speed, 0.0, 0.0], controller=controller)
    simulator.AdvanceTo(0.02)
    command = system.GetOutputPort("velocity_command").Eval(context)
    qp = system._qp
    assert system.GetOutputPort("qp_info").Eval(context)[2] != STATUS_STOPPED
    assert qp.collision_rows_active > 0
    n_det = qp.C.shape[0] - C.max_rows
    assert np.all(qp.C[n_det:, :N] @ command <= qp.u[n_det:] + 1e-5)  # the dampers kept
    assert command[0] < 0.0  # the base backs away
    assert system.GetOutputPort("failures").Eval(context)[0] == 0


def test_the_velocity_along_the_heading_drops_the_part_across_it():
    """APVS's estimate at a loss on target_reverses (seed 2): 9 degrees off the heading."""
    yaw = 0.3
    R_WT = rot_z(yaw) @ P.frames.X_TCstar()[:3, :3]  # any board orientation on the vehicle
    x_T_V = R_WT.T @ np.array([math.cos(yaw), math.sin(yaw), 0.0])  # the vehicle's x in {T}
    v = np.array([-0.784, -0.129, 0.3])
    along = along_heading(v, R_WT, x_T_V)
    heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    np.testing.assert_allclose(along, (v @ heading) * heading, atol=1e-15)
    np.testing.assert_array_equal(along_heading(v, R_WT, np.array([0.0, 0.0, 0.0])), 0.0)


def test_the_carry_accelerates_a_moving_target_and_holds_it_after_the_horizon():
    X = np.eye(4)
    a, moving, top, horizon = 1.0, 0.05, 1.0, 5.0
    v = np.array([-0.6, 0.0, 0.0])
    # 0.4 s to reach 1 m/s (0.32 m), then 0.6 s at it: 0.92 m in 1 s
    X_1, v_1 = carried_target(X, v, 1.0, horizon, a, moving, top)
    np.testing.assert_allclose(X_1[:3, 3], [-0.92, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(v_1, [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_array_equal(X_1[:3, :3], np.eye(3))
    X_late, v_late = carried_target(X, v, 7.0, horizon, a, moving, top)  # held from 5 s
    np.testing.assert_allclose(X_late[:3, 3], [-(0.32 + 4.6), 0.0, 0.0], atol=1e-12)
    np.testing.assert_array_equal(v_late, 0.0)
    slow = np.array([0.0, 0.04, 0.0])  # at rest: carried at its own speed, never faster
    X_s, v_s = carried_target(X, slow, 2.0, horizon, a, moving, top)
    np.testing.assert_allclose(X_s[:3, 3], [0.0, 0.08, 0.0], atol=1e-12)
    np.testing.assert_array_equal(v_s, slow)
    fast = np.array([1.5, 0.0, 0.0])  # beyond the top speed already: no faster
    np.testing.assert_allclose(carried_target(X, fast, 1.0, horizon, a, moving, top)[0][:3, 3],
                               [1.5, 0.0, 0.0], atol=1e-12)
    still = carried_target(X, np.zeros(3), 1.0, horizon, a, moving, top)
    np.testing.assert_array_equal(still[0], X)


def _stopped(system, context) -> bool:
    command = system.GetOutputPort("velocity_command").Eval(context)
    return bool(np.all(command == 0.0)
                and system.GetOutputPort("qp_info").Eval(context)[2] == STATUS_STOPPED)


def test_the_guard_waits_for_the_vehicle_and_holds_it_after_its_horizon():
    """Far off, the stopped robot stays stopped (the paper's stop). The vehicle lost at
    0.5 m/s is carried on accelerating (ipvs.acceleration_std, 1 m/s^2) up to the base's
    1 m/s: about 0.9 s later it is within d_i and the robot moves (at its last speed it
    would take about 1.6 s). With a horizon that ends first, the vehicle is held short of
    d_i and the robot never moves. A vehicle at rest stays at rest."""
    system, context, simulator = _lost_target(1.0, [-0.5, 0.0, 0.0])
    simulator.AdvanceTo(0.1)
    assert _stopped(system, context)
    simulator.AdvanceTo(1.2)  # (the robot does not move here: past about 1.4 s, inside it)
    assert np.abs(system.GetOutputPort("velocity_command").Eval(context)).max() > 0.1
    short = dataclasses.replace(C, guard_horizon_s=0.5)
    system, context, simulator = _lost_target(1.0, [-0.5, 0.0, 0.0], short)
    simulator.AdvanceTo(2.5)
    assert _stopped(system, context)
    # at rest (slower than the odometry's drift): held where it was lost, beyond d_i
    system, context, simulator = _lost_target(0.6, [-P.ipvs.frame_drift_std, 0.0, 0.0])
    simulator.AdvanceTo(3.0)
    assert _stopped(system, context)


def test_while_the_servo_coasts_the_dampers_take_the_carried_vehicle():
    """Tracking still on, the measurement gone (recover's coasting, or stop's lost_timeout_s):
    the FoV term keeps the held pose, the dampers the carried one, which comes within reach
    of the standing robot; the held one never would."""
    system, context, simulator = _lost_target(1.0, [-0.5, 0.0, 0.0])
    system.GetInputPort("tracking").FixValue(context, [1.0])
    simulator.AdvanceTo(0.5)
    assert system._qp.collision_rows_active == 0
    simulator.AdvanceTo(1.2)
    assert system._qp.collision_rows_active > 0
    assert system.GetOutputPort("failures").Eval(context)[0] == 0


def test_dampers_that_cannot_all_be_kept_keep_the_closest():
    """A vehicle turned 0.5 rad, overlapping the wrists, and closing at 1 m/s: the collision
    dampers together are infeasible, so the step is solved with the closest alone, which
    backs the robot away instead of failing."""
    qp = WholeBodyQp("dt2c", collision=C)
    base, arm = np.zeros(3), np.array(ARM_HOME)
    q = _q(base, arm)
    kin = qp.kinematics.compute(q)
    X_CT = rigid_inverse(kin.X_WC) @ _X_WT(_near_board(base, arm, 0.5))
    vehicle = _near_board(base, arm, -0.1) + np.array([0.0, 0.0, 0.5])
    solution = qp.step(q, np.zeros(6), X_CT, v_WT=np.array([-1.0, 0.0, 0.0]),
                       X_WT_obstacle=_X_WT(vehicle))
    assert qp.collision_relaxed_steps == 1
    assert solution.ok and solution.qdot[0] < 0.0


@pytest.mark.parametrize("yaw", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("gap", [-0.8, -1.0])
def test_a_vehicle_deep_in_the_chassis_leaves_no_row_the_joints_cannot_move(gap, yaw):
    """The board 0.8-1.0 m past the camera toward the robot: the chassis lies 0.32 m deep in
    the vehicle's box, their normal vertical, so no joint moves that distance (its row would
    be 0 qdot <= a negative bound). It gets no row, and the step solves."""
    qp = WholeBodyQp("dt2c", collision=C)
    base, arm = np.zeros(3), np.array(ARM_HOME)
    q = _q(base, arm)
    kin = qp.kinematics.compute(q)
    X_CT = rigid_inverse(kin.X_WC) @ _X_WT(_near_board(base, arm, 0.5))
    vehicle = _near_board(base, arm, gap) + np.array([0.0, 0.0, yaw])
    solution = qp.step(q, np.zeros(6), X_CT, v_WT=np.array([-1.0, 0.0, 0.0]),
                       X_WT_obstacle=_X_WT(vehicle))
    deep = [p for p in qp.collision_pairs if p.link == BASE_FRAME and p.d < -0.3]
    assert deep and all(np.abs(p.a).max() < 1e-9 for p in deep)
    rows = slice(qp._n_det, qp._n_det + qp.collision_rows_active)
    moved = np.abs(qp.C[rows, :N]).max(axis=1) > 1e-9
    assert np.all(moved | (qp.u[rows] >= 0.0))  # no row 0 qdot <= a negative bound
    assert solution.ok


def test_an_unreachable_damper_asks_for_the_fastest_rate_the_qp_allows():
    """A vehicle at the wrist closing at 1 m/s asks for more retreat than the robot has. The
    row's bound is the least rate (1b)-(1d) allow on the inset box (HiGHS's LP), well
    beyond the eased fraction of the box's fastest rate (vDT²C's easing), and the QP meets
    it."""
    qp = WholeBodyQp("dt2c", collision=C)
    base, arm = np.zeros(3), np.array(ARM_HOME)
    q = _q(base, arm)
    kin = qp.kinematics.compute(q)
    X_CT = rigid_inverse(kin.X_WC) @ _X_WT(_near_board(base, arm, 0.5))
    solution = qp.step(q, np.zeros(6), X_CT, v_WT=np.array([-1.0, 0.0, 0.0]),
                       X_WT_obstacle=_X_WT(_near_board(base, arm, 0.0)))
    a, bound = qp.C[0, :N], qp.u[0]
    lower, upper = qp.x_lower, qp.x_upper
    inset = 0.5 * P.whole_body_qp.scale_margin * (upper - lower)
    lp = linprog(np.r_[a, np.zeros(6)], A_eq=qp.G, b_eq=qp.b,
                 bounds=list(zip(lower + inset, upper - inset, strict=True)))
    assert bound == pytest.approx(lp.fun, abs=1e-6)
    box_fastest = np.minimum(a * lower[:N], a * upper[:N]).sum()
    assert bound < (EASING + 0.2) * box_fastest  # beyond vDT²C's easing
    assert solution.ok and a @ solution.qdot[:N] <= bound + 1e-6


@pytest.mark.parametrize("keep_active_sets", [True, False])
def test_each_pair_s_fastest_rate_is_warm_started_from_its_own_last_lp(keep_active_sets):
    """Two rows (two pairs) in alternation, the robot moving a little between steps: each
    rate is HiGHS's optimum, and each pair's LP starts from its own last one: answered at
    its last optimum's vertex; with those forgotten, by ProxQP warm-started from its own
    last solution in a few iterations (started from the other pair's optimum it takes
    several times more: docs/collision.md)."""
    qp = WholeBodyQp("dt2c")
    rate = FastestRate(P)
    rng = np.random.default_rng(4)
    rows = {"wrist": rng.normal(size=N), "chassis": np.r_[rng.normal(size=3), np.zeros(6)]}
    iterations = []
    for k in range(6):
        q = _q(np.zeros(3), np.array(ARM_HOME) + 0.01 * k)
        qp.step(q, np.zeros(6), None)
        lower, upper = qp.x_lower, qp.x_upper
        inset = 0.5 * P.whole_body_qp.scale_margin * (upper - lower)
        for key, a in rows.items():
            lp = linprog(np.r_[a, np.zeros(6)], A_eq=qp.G, b_eq=qp.b,
                         bounds=list(zip(lower + inset, upper - inset, strict=True)))
            if k and not keep_active_sets:
                rate._solvers[key][1].reset()
            assert rate.solve(a, qp.G, qp.b, lower, upper, key) == pytest.approx(lp.fun, abs=1e-9)
            if k and not keep_active_sets:
                iterations.append(rate._solvers[key][0].qp.results.info.iter)
    if keep_active_sets:
        assert [rate._solvers[key][1].kept for key in rows] == [5, 5]
    else:
        assert max(iterations) <= 5


def test_the_carried_vehicle_rests_against_the_robot_not_inside_it():
    """The guard's carried vehicle never lies inside the robot: one carried 1 m into a
    standing robot is cut back along its motion to d_s from the robot's nearest link, to
    within the bisection's resolution; one clear of the robot is left where it is; and a
    carry that even its last measured pose leaves too close is cut back to that pose."""
    base, arm = np.zeros(3), np.array(ARM_HOME)
    q = _q(base, arm)
    direction = np.array([-1.0, 0.0, 0.0])  # toward the robot
    measured = _X_WT(_near_board(base, arm, 0.4))
    carried = measured.copy()
    carried[:3, 3] += 1.0 * direction
    X = MODEL.back_off(q, carried, direction, 1.0, C.d_s)
    np.testing.assert_allclose(X[:3, :3], carried[:3, :3])
    cut = carried[0, 3] - X[0, 3]
    assert 0.0 < -cut < 1.0 and np.allclose(X[1:3, 3], carried[1:3, 3])
    MODEL.set_state(q, X)
    assert C.d_s <= MODEL.closest()["target"] <= C.d_s + 1.0 / 1024 + 1e-9
    np.testing.assert_array_equal(MODEL.back_off(q, measured, direction, 1.0, C.d_s), measured)
    inside = _X_WT(_near_board(base, arm, -0.3))
    np.testing.assert_allclose(
        MODEL.back_off(q, inside + 0.0, direction, 0.1, C.d_s)[0, 3], inside[0, 3] + 0.1)


def test_clearances_along_a_run():
    """distance_log: the least robot-target distance the pair query gives, and a positive
    self distance at the start pose."""
    base, arm = np.array([0.0, 0.0, 0.0]), np.array(ARM_HOME)
    vehicle = _near_board(base, arm, 0.15)
    far = vehicle + np.array([3.0, 0.0, 0.0])
    distances = distance_log(np.array([_q(base, arm)] * 2), np.array([vehicle, far]))
    MODEL.set_state(_q(base, arm), None, vehicle)
    assert distances["robot_target_distance_m"][0] == pytest.approx(
        MODEL.closest()["target"], abs=1e-9)
    assert distances["robot_target_distance_m"][0] < 0.3
    assert distances["robot_target_distance_m"][1] > 2.5
    assert np.all(distances["self_distance_m"] > 0.1)


def test_a_low_board_is_where_the_vehicle_hangs_it():
    """The camera at the fold scenario's start pose (1.2 m high), the vehicle placed so that
    the board on its mast (0.65-1.25 m) would hold the camera: the robot is clear of the
    vehicle with the board hung low (its top 0.70 m high); the estimated board's pose
    places the vehicle alike."""
    scenario = load_scenario("arm_fold_static")
    board = scenario.target.board
    q = _q(np.zeros(3), np.array(scenario.robot.arm_q))
    low = CollisionModel(board=board)
    X_WC = RobotKinematics().compute(np.r_[q, np.zeros(N)]).X_WC
    x_VT_mast = np.linalg.inv(vehicle_in_board())[0, 3]
    vehicle = np.array([X_WC[0, 3] - x_VT_mast, 0.0, 0.0])  # the mast's board's face at {C}
    low.set_state(q, None, vehicle)
    hung = low.closest()["target"]
    MODEL.set_state(q, None, vehicle)
    assert hung > 0.0 > MODEL.closest()["target"]
    X_WV = RigidTransform([vehicle[0], vehicle[1], 0.0])  # yaw 0
    X_WT = X_WV.GetAsMatrix4() @ np.linalg.inv(vehicle_in_board(board))
    low.set_state(q, X_WT)
    assert low.closest()["target"] == pytest.approx(hung, abs=1e-12)


# A sample of a target_reverses_curved run (IPVS + vDT²C, seed 2, projected, dampers off) with
# the chassis touching the vehicle: there Drake's gradient of two touching boxes fails its own
# check (distance_to_shape_touching.cc), which pydrake raises as SystemExit.
_TOUCHING_Q = [1.9771589298978434, -1.8802993809683068, 0.6106416936367073, 0.26593454820667084,
               -1.208333201540216, 1.0739624454046004, 0.15463971457712758, 1.7365674196061556,
               0.0006750677638700785]
_TOUCHING_VEHICLE = [2.900000000000002, -0.8999999999999995, 0.6382372472496144]


@pytest.mark.parametrize("links", ["metrics", "controller"])
def test_touching_boxes_are_queried_again_not_fatal(links):
    """The touching sample: the run's clearances and the controller's pairs are still given
    (the state nudged by 1e-9), the contact at about zero distance, and the retry counted."""
    model = CollisionModel((BASE_FRAME, *ARM_LINKS)) if links == "metrics" else CollisionModel()
    model.set_state(np.array(_TOUCHING_Q), None, np.array(_TOUCHING_VEHICLE))
    least = model.closest() if links == "metrics" else {
        "target": min(p.d for p in model.pairs(C.d_i) if p.obstacle == "target")}
    assert abs(least["target"]) < 1e-6
    assert model.touching_retries == 1


def test_no_target_known_leaves_only_the_robots_own_pairs():
    MODEL.set_state(_q([0.0, 0.0, 0.0], ARM_HOME), None)
    assert all(p.obstacle != "target" for p in MODEL.pairs(10.0))
    assert {p.obstacle for p in MODEL.pairs(10.0)} == {"base", "ground"}


def test_the_collision_parameters_come_from_the_yaml():
    assert isinstance(C, CollisionParams)
    assert (C.xi, C.d_i, C.d_s) == (1.0, 0.3, 0.05) and C.max_rows > 0


@pytest.mark.slow
def test_the_reversing_target_hits_the_robot_and_the_summary_says_so():
    """diagrams/target_reverses.yaml shows the hazard: the vehicle backs into the robot
    (APVS + HMC, without the dampers), seen by the simulated contact and the clearances."""
    scenario = configure(load_scenario("target_reverses"), "apvs+hmc", 1, "projected", 16.0)
    _, summary = run(scenario)
    assert summary["contact_time_s"] > 0.5
    assert summary["min_robot_target_distance_m"] <= 0.0
    assert summary["min_self_distance_m"] > C.d_s


@pytest.mark.slow
def test_the_guard_gives_way_to_the_reversing_target_and_tracking_resumes():
    """diagrams/target_reverses.yaml with the dampers and IPVS + HMC (seed 1; the run of
    docs/collision.md's second guard): the board is lost as the vehicle backs in, the guard
    keeps the robot off it, and the servo tracks it again and converges."""
    scenario = configure(load_scenario("target_reverses",
                                       ["whole_body.collision_avoidance=true"]),
                         "ipvs+hmc", 1, "projected")
    _, summary = run(scenario)
    assert summary["contact_time_s"] == 0.0
    assert summary["min_robot_target_distance_m"] >= C.d_s
    assert summary["lost_max_s"] > 1.0  # the board was lost on the way in
    assert summary["reacquired_and_converged"]

