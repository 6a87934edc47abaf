"""Collision and self-collision avoidance (ours; the paper's future work): NEO's velocity
dampers (Haviland and Corke, RA-L 2021) as inequality rows of the whole-body QP.

For a pair of a robot link A and an obstacle B closer than the influence distance d_i, with
d their signed distance and n the unit normal from B to A at their closest points (Ca on A,
Cb on B), the damper asks

    d_dot = n^T (v_Ca - v_Cb) >= -xi (d - d_s) / (d_i - d_s)                          (C1)

so that d approaches the stopping distance d_s no faster than xi (d - d_s) / (d_i - d_s),
and is pushed back out below it. With v_Ca = J_Ca qdot (J_Ca the translational Jacobian of
the point Ca in {W}, its base columns turned into the base-frame convention of qdot) and, for
an obstacle on the robot itself (its base), v_Cb = J_Cb qdot, (C1) is the row

    -n^T (J_Ca - J_Cb) qdot <= xi (d - d_s) / (d_i - d_s) - n^T v_Cb,ext              (C2)

where v_Cb,ext is the velocity of an obstacle off the robot (the target's; zero: taken as
static, as NEO's own obstacles). For an obstacle closing in (n^T v_Cb,ext > 0), d in (C2) is
the distance ``look_ahead_s`` later, d - look_ahead_s n^T v_Cb,ext (ours): the robot's drives
follow a command with a first-order lag (sim/plant.py), so a damper that starts asking for
motion only at the distance where an instantaneous response would suffice starts too late.

The rows come from the controller's own kinematics (:mod:`dt2c_drake.control.kinematics`),
not from a Jacobian per point: a joint's column of the point P's Jacobian is its column of
the flange origin E's, J_v,j + J_w,j x (p_P - p_E), for the joints that move P's link (zero
for the others), so with B_J_E = [J_v; J_w] (in {B}, the base-frame convention of qdot)

    n^T J_P = [n; (p_P - p_E) x n]^T B_J_E over the columns of the joints moving P    (C3)

As p_Ca - p_Cb = d n, the 6-vector is the same at Ca and at Cb, so a pair's row is (C3) at
Cb over the columns that move the link and not the obstacle (for the chassis and the
ground's carrier, the base's motion common to both points cancels). Cb is placed in {B}
from the obstacle's planar pose (the base's x, y, yaw; the carrier's x, y; the vehicle's).

The distances and the closest points come from Drake's SceneGraph (signed-distance queries,
``ComputeSignedDistancePairwiseClosestPoints`` within d_i, collision filters allowing only
the pairs below) on the controller's own model (:class:`CollisionModel`): the robot's
collision geometry, the target vehicle's boxes placed from the *estimated* target pose, and
the ground, a box under the robot that moves with the base's x and y (never yawing). Pairs:

- camera, wrist and forearm links, and the base's chassis, against the target vehicle;
- the arm's links from the forearm on against the base's chassis and the ground.
"""

import dataclasses
import logging
import math
import operator
from collections.abc import Callable

import numpy as np
from pydrake.geometry import (
    Box,
    CollisionFilterDeclaration,
    GeometryId,
    GeometrySet,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, CoulombFriction
from pydrake.systems.framework import DiagramBuilder

from dt2c_drake.control.detectability import eased, velocity_damper
from dt2c_drake.control.kinematics import KinematicsResult, RobotKinematics
from dt2c_drake.drake_failure import is_drake_failure
from dt2c_drake.models import (
    BASE_FRAME,
    BASE_YAW,
    TARGET_BODY,
    Board,
    N,
    add_robot,
    add_target,
    vehicle_in_board,
    vehicle_measurement,
)
from dt2c_drake.params import CollisionParams

# The robot's links in each group of pairs (SDF link names), and the ground's carrier.
TARGET_NEAR_LINKS = ("base_link", "ur_forearm_link", "ur_wrist_1_link", "ur_wrist_2_link",
                     "ur_wrist_3_link")
# The upper arm is left out: its mount keeps it inside d_i of the chassis at the start pose,
# so its damper would act at every step to guard a contact the shoulder's own geometry
# prevents (docs/collision.md).
ARM_LINKS = ("ur_forearm_link", "ur_wrist_1_link", "ur_wrist_2_link", "ur_wrist_3_link")
GROUND_CARRIER = "base_y_link"  # moves with the base's x and y, never yaws
_GROUND_SIZE_M = (20.0, 20.0, 0.2)  # top face at z = 0
_FAR_M = 1.0e3  # where an unknown target is put: beyond every query
_INACTIVE_BOUND = 1.0  # an inactive row: 0 qdot <= 1
# A pair whose row has no entry above this (m/s per joint rate) is one no joint moves at
# first order (boxes overlapping deep, their normal vertical: the base moves in the plane).
# If it asks for motion away it gets no row: 0 qdot <= bound < 0 would make the QP infeasible.
_NULL_ROW = 1e-9
# A pair's obstacle is its geometry of higher rank: the target before the ground before the
# chassis (the chassis is also a link, against the target); 0: a robot link only.
_OBSTACLE_RANK = {"base": 1, "ground": 2, "target": 3}
_OBSTACLES = {rank: name for name, rank in _OBSTACLE_RANK.items()}
_TARGET_RANK = _OBSTACLE_RANK["target"]
# Drake's gradient of two touching boxes can fail its own check; the query is then tried
# again with every joint moved by these (rad or m), each far below any distance that matters.
_TOUCHING_NUDGES = (1e-9, 1e-7, 1e-5)
_BACK_OFF_BISECTIONS = 10  # CollisionModel.back_off: its cut to 1/1024 of the travel

log = logging.getLogger(__name__)


@dataclasses.dataclass(slots=True)
class DistancePair:
    """One pair within reach: its robot link ``link``, its obstacle ``obstacle`` (``target``,
    ``base`` or ``ground``) and that one's geometry ``part``, the signed distance ``d`` and
    the row ``a`` (9) with
    d_dot = a qdot - n^T v_Cb,ext (:mod:`module docstring <dt2c_drake.control.collision>`)."""

    link: str
    obstacle: str
    part: str  # the obstacle's geometry (e.g. the vehicle's board or chassis)
    d: float
    a: np.ndarray
    n: np.ndarray  # the unit normal from the obstacle to the link, in {W}


@dataclasses.dataclass(frozen=True, slots=True)
class _Geometry:
    """A geometry of the model: its body's name, its own, its obstacle's rank in
    ``_OBSTACLE_RANK`` (0: none), the robot's velocity columns that move its body (9: 1.0
    or 0.0; none for the vehicle) and, for an obstacle, which planar pose places its body
    (``base``: the base's x, y, yaw; ``carrier``: its x and y only; ``vehicle``; else
    None) and the geometry's pose X_PG in that pose's frame {P} (X_WP = the planar pose's
    yaw and x, y; X_PG = X_WG at zero positions)."""

    link: str
    name: str
    rank: int
    columns: np.ndarray
    planar: str | None
    X_PG: tuple[tuple[float, ...], ...]  # its top three rows


@dataclasses.dataclass(frozen=True, slots=True)
class _AllowedPair:
    """An allowed pair as SceneGraph reports it: whether its geometry A is the robot link's,
    the link's name, the obstacle's kind (``target``, ``base`` or ``ground``) and geometry,
    and the pair's row columns (9: those that move the link and not the obstacle, 1.0)."""

    link_is_A: bool
    link: str
    kind: str
    obstacle: _Geometry
    columns: np.ndarray


_by_distance = operator.attrgetter("d")


class CollisionModel:
    """The controller's collision model (module docstring): :meth:`set_state` places the
    robot at q (9: the plant's base x, y, yaw in {W}, then the arm) and the target vehicle
    from an estimated X_WT (None: no target known); :meth:`pairs` gives the pairs within a
    distance, each with its damper's row. ``target_links``: the robot's links paired with
    the target (default: the controller's; the run's metrics take every link); ``board``:
    where the vehicle's board stands (:data:`~dt2c_drake.models.Board`)."""

    def __init__(self, target_links: tuple[str, ...] = TARGET_NEAR_LINKS,
                 board: Board = None) -> None:
        builder = DiagramBuilder()
        self.plant, self._scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        plant = self.plant
        # collision geometry only: every pose update costs per geometry
        self._robot = add_robot(plant, collision=True, visual=False)
        self._target = add_target(plant, collision=True, visual=False, board=board)
        carrier = plant.GetBodyByName(GROUND_CARRIER, self._robot)
        x, y, z = _GROUND_SIZE_M
        self._ground = plant.RegisterCollisionGeometry(
            carrier, RigidTransform([0.0, 0.0, -0.5 * z]), Box(x, y, z), "ground",
            CoulombFriction())
        plant.Finalize()
        self._diagram = builder.Build()
        self._context = self._diagram.CreateDefaultContext()
        self._plant_context = plant.GetMyMutableContextFromRoot(self._context)
        if plant.num_velocities(self._robot) != N or plant.GetVelocities(
                self._plant_context, self._robot).size != N:
            raise RuntimeError("CollisionModel: the robot's velocities are not its 9 joints")
        inspector = self._scene_graph.model_inspector()

        def geometries(names: tuple[str, ...], instance=self._robot) -> list[GeometryId]:
            return [g for name in names for g in plant.GetCollisionGeometriesForBody(
                plant.GetBodyByName(name, instance))]

        near, arm = geometries(target_links), geometries(ARM_LINKS)
        base = geometries((BASE_FRAME,))
        target = geometries((TARGET_BODY,), self._target)
        manager = self._scene_graph.collision_filter_manager(
            self._scene_graph.GetMyMutableContextFromRoot(self._context))
        manager.Apply(CollisionFilterDeclaration().ExcludeWithin(
            GeometrySet(inspector.GetAllGeometryIds())))
        manager.Apply(CollisionFilterDeclaration()
                      .AllowBetween(GeometrySet(near), GeometrySet(target))
                      .AllowBetween(GeometrySet(arm), GeometrySet([*base, self._ground])))
        self._obstacle = {**dict.fromkeys(target, "target"), **dict.fromkeys(base, "base"),
                          self._ground: "ground"}
        zero = plant.CreateDefaultContext()
        plant.SetPositions(zero, np.zeros(plant.num_positions()))
        robot_v = plant.GetJointByName("base_x", self._robot).velocity_start()
        # the robot's and the vehicle's positions within the plant's, set in one call (each
        # call notifies every cache entry that depends on q)
        self._positions = np.zeros(plant.num_positions())
        self._robot_q, self._target_q = (
            plant.GetPositionsFromArray(m, np.arange(plant.num_positions())).astype(np.intp)
            for m in (self._robot, self._target))
        columns = {}  # body index -> the robot's velocity columns that move it
        for joint in plant.GetJointIndices(self._robot):
            if plant.get_joint(joint).num_velocities():
                for body in plant.GetBodiesKinematicallyAffectedBy([joint]):
                    columns.setdefault(body, np.zeros(N))[
                        plant.get_joint(joint).velocity_start() - robot_v] = 1.0
        self._geometry = {}
        for g in [*near, *arm, *base, *target, self._ground]:
            body = plant.GetBodyFromFrameId(inspector.GetFrameId(g))
            moved_by = columns.get(body.index(), np.zeros(N))
            planar = (None if g not in self._obstacle else "vehicle" if g in target
                      else "base" if moved_by[BASE_YAW] else "carrier")
            X_PG = plant.EvalBodyPoseInWorld(zero, body).GetAsMatrix4() @ (
                inspector.GetPoseInFrame(g).GetAsMatrix4())
            self._geometry[g] = _Geometry(body.name(), inspector.GetName(g),
                                          _OBSTACLE_RANK.get(self._obstacle.get(g), 0),
                                          moved_by, planar, tuple(map(tuple, X_PG[:3].tolist())))
        # each allowed pair, in either order of its geometries' ids: its link and obstacle
        self._allowed = {}
        for a, b in (*((a, b) for a in near for b in target),
                     *((a, b) for a in arm for b in [*base, self._ground])):
            link, obstacle = self._geometry[a], self._geometry[b]
            for first, second, link_is_A in ((a, b, True), (b, a, False)):
                self._allowed[first.get_value(), second.get_value()] = _AllowedPair(
                    link_is_A, link.link, _OBSTACLES[obstacle.rank], obstacle,
                    link.columns - obstacle.columns)
        X_WB0 = plant.GetFrameByName(BASE_FRAME, self._robot).CalcPoseInWorld(zero)
        if not X_WB0.IsNearlyIdentity(1e-12):  # (C3) takes {B} as the base's planar frame
            raise RuntimeError(f"CollisionModel: {BASE_FRAME} is not at the origin at zero "
                               f"positions: {X_WB0.GetAsMatrix4().tolist()}")
        self._X_TV = vehicle_in_board(board)
        # SceneGraph's query object is live (each query updates the poses from the context's
        # positions): evaluated once, not per query
        self._query = plant.get_geometry_query_input_port().Eval(self._plant_context)
        self._kinematics: RobotKinematics | None = None  # for a state set without one
        self.touching_retries = 0  # queries tried again after Drake's touching-box failure

    def set_state(self, q: np.ndarray, X_WT: np.ndarray | None,
                  vehicle_pose: np.ndarray | None = None,
                  kin: KinematicsResult | None = None) -> None:
        """The robot at ``q`` (9; plant convention) and the target vehicle where the pose
        estimate ``X_WT`` (4 x 4) puts it (its planar pose: x, y and the yaw of its body), or
        at ``vehicle_pose`` (its joints' [x, y, yaw]); neither: none. ``kin``: the
        controller's kinematics at ``q`` (its B_J_E gives the rows; None: evaluated when
        the rows are asked for)."""
        if vehicle_pose is not None:
            target = vehicle_pose
        elif X_WT is None:
            target = [_FAR_M, _FAR_M, 0.0]
        else:
            target = vehicle_measurement(X_WT, self._X_TV)[0]
        positions = self._positions
        positions[self._robot_q] = q
        positions[self._target_q] = target
        self.plant.SetPositions(self._plant_context, positions)
        x, y, yaw = q[:3].tolist()
        c, s = math.cos(yaw), math.sin(yaw)
        x_v, y_v, yaw_v = target.tolist() if isinstance(target, np.ndarray) else target
        dx, dy = x_v - x, y_v - y
        self._kin, self._cos_sin_yaw = kin, (c, s)
        # each planar frame {P} in {B}: (cos, sin) of its yaw there and its origin's x, y
        self._planar_in_B = {"base": (1.0, 0.0, 0.0, 0.0), "carrier": (c, -s, 0.0, 0.0),
                             "vehicle": (math.cos(yaw_v - yaw), math.sin(yaw_v - yaw),
                                         c * dx + s * dy, c * dy - s * dx)}

    def closest(self) -> dict[str, float]:
        """The least signed distance to each obstacle (``target``, ``base``, ``ground``) over
        the allowed pairs at the state set (inf: none)."""
        least = dict.fromkeys(("target", "base", "ground"), math.inf)
        for pair in self._signed_distances(math.inf):
            obstacle = _OBSTACLES[max(self._geometry[pair.id_A].rank,
                                      self._geometry[pair.id_B].rank)]
            least[obstacle] = min(least[obstacle], pair.distance)
        return least

    def pairs(self, max_distance: float) -> list[DistancePair]:
        """The allowed pairs closer than ``max_distance`` at the state set, each with n, d and
        its row a (d_dot = a qdot for a static obstacle; qdot in the base-frame convention
        of :mod:`dt2c_drake.control.kinematics`: (C3)), closest first."""
        found = self._signed_distances(max_distance)
        if not found:
            return []
        kin = self._kin
        if kin is None:
            if self._kinematics is None:
                self._kinematics = RobotKinematics()
            kin = self._kin = self._kinematics.compute(
                self.plant.GetPositions(self._plant_context, self._robot))
        B_J_E = kin.B_J_E
        ex, ey, ez = kin.X_BE[:3, 3].tolist()
        c, s = self._cos_sin_yaw
        out = []
        for pair in found:
            allowed = self._allowed[pair.id_A.get_value(), pair.id_B.get_value()]
            if allowed.link_is_A:
                p_GCb, n = pair.p_BCb, pair.nhat_BA_W
            else:  # A is the obstacle
                p_GCb, n = pair.p_ACa, -pair.nhat_BA_W
            obstacle = allowed.obstacle
            (g00, g01, g02, g03), (g10, g11, g12, g13), (g20, g21, g22, g23) = obstacle.X_PG
            gx, gy, gz = p_GCb.tolist()
            px, py = g00 * gx + g01 * gy + g02 * gz + g03, g10 * gx + g11 * gy + g12 * gz + g13
            cp, sp, tx, ty = self._planar_in_B[obstacle.planar]
            rx, ry = cp * px - sp * py + tx - ex, sp * px + cp * py + ty - ey
            rz = g20 * gx + g21 * gy + g22 * gz + g23 - ez  # (C3): p_Cb - p_E, in {B}
            nx, ny, nz = n.tolist()
            nx, ny = c * nx + s * ny, c * ny - s * nx
            a = np.array([nx, ny, nz, ry * nz - rz * ny, rz * nx - rx * nz, rx * ny - ry * nx]
                         ) @ B_J_E
            a *= allowed.columns
            out.append(DistancePair(allowed.link, allowed.kind, obstacle.name, pair.distance, a,
                                    n))
        if len(out) > 1:
            out.sort(key=_by_distance)
        return out

    def back_off(self, q: np.ndarray, X_WT: np.ndarray, direction: np.ndarray, travel: float,
                 d_min: float) -> np.ndarray:
        """The vehicle placed by ``X_WT`` (4 x 4), moved there along ``direction`` (3, unit)
        by ``travel``, cut back against that motion by the least cut in [0, travel] that
        leaves none of the robot's links (at ``q``) within ``d_min`` of it (to 1/1024 of the
        travel, by bisection); the whole travel if even that does not. The state is left
        set at ``q`` and the result."""
        def placed(cut: float) -> tuple[np.ndarray, bool]:
            X = X_WT.copy()
            X[:3, 3] -= cut * direction
            self.set_state(q, X)
            return X, any(self._geometry[p.id_A].rank == _TARGET_RANK
                          or self._geometry[p.id_B].rank == _TARGET_RANK
                          for p in self._signed_distances(d_min))
        X, too_close = placed(0.0)
        if not too_close or not travel > 0.0:
            return X
        X_far, too_close = placed(travel)
        if too_close:
            return X_far
        near, far = 0.0, travel
        for _ in range(_BACK_OFF_BISECTIONS):
            cut = 0.5 * (near + far)
            X, too_close = placed(cut)
            if too_close:
                near = cut
            else:
                far, X_far = cut, X
        self.set_state(q, X_far)
        return X_far

    def _signed_distances(self, max_distance: float) -> list:
        """SceneGraph's pairs within ``max_distance`` at the state set. Where two boxes touch
        (|d| < 1e-14) Drake's normal can fail its own check (a pair of a run's log did:
        tests/test_collision.py); the state is then nudged, every joint of the robot and the
        vehicle by the same small amount, and the query run again, so that a control step
        never dies on it (counted in ``touching_retries``, logged once)."""
        pairs, failure = self._try_query(max_distance)
        if failure is None:
            return pairs
        plant, context = self.plant, self._plant_context
        q, target = (plant.GetPositions(context, m) for m in (self._robot, self._target))
        for nudge in _TOUCHING_NUDGES:
            plant.SetPositions(context, self._robot, q + nudge)
            plant.SetPositions(context, self._target, target + nudge)
            pairs, again = self._try_query(max_distance)
            if again is None:
                if not self.touching_retries:
                    log.warning("collision query: %s (two touching boxes); queried again with "
                                "every joint moved by %g", failure, nudge)
                self.touching_retries += 1
                return pairs
        raise RuntimeError(f"collision query failed at q = {q.tolist()}, vehicle "
                           f"{target.tolist()}, even nudged: {failure}") from failure

    def _try_query(self, max_distance: float) -> tuple[list, SystemExit | None]:
        """The query's pairs, or Drake's failed check (:mod:`dt2c_drake.drake_failure`)."""
        try:
            return self._query.ComputeSignedDistancePairwiseClosestPoints(max_distance), None
        except SystemExit as exc:
            if not is_drake_failure(exc):
                raise
            return [], exc


def damper_rows(pairs: list[DistancePair], params: CollisionParams, x_lower: np.ndarray,
                x_upper: np.ndarray, A: np.ndarray, u: np.ndarray, easing: float,
                v_obstacle: np.ndarray | None = None,
                fastest_rate: Callable[[np.ndarray, tuple[str, str]], float | None] | None = None,
                zero_in_box: bool = False) -> int:
    """(C2) for the ``params.max_rows`` closest ``pairs`` within d_i (a target closing in:
    within d_i ``look_ahead_s`` later) into ``A`` (max_rows x 9) and ``u``; the other rows
    inactive (0 qdot <= 1). ``v_obstacle`` (3): the target's velocity in {W} (None: static).

    A bound that asks for motion away (negative: inside d_s, or a target closing in) is
    eased to ``fastest_rate`` of its row where that is above it (the least rate the QP's own
    constraints allow, :class:`~dt2c_drake.control.qp.FastestRate`, given the row and its
    pair's (link, part)): a robot that cannot give way fast enough gives way as fast as it
    can. Without ``fastest_rate``, or if it fails, as vDT²C's dampers
    (``detectability_rows``): a bound the box [x_lower, x_upper] cannot meet is ``eased`` by
    ``easing``. Such a pair that no joint moves at first order gets no row. Returns the
    rows set. ``zero_in_box``: qdot = 0 is in the box (a bound >= 0 then needs no easing)."""
    A.fill(0.0)
    u.fill(_INACTIVE_BOUND)
    k = 0
    for pair in pairs:
        if k == params.max_rows:
            break
        closing = (float(pair.n @ v_obstacle)
                   if v_obstacle is not None and pair.obstacle == "target" else 0.0)
        bound = velocity_damper(pair.d - params.look_ahead_s * max(closing, 0.0), params.d_i,
                                params.d_s, params.xi)
        if bound is None:
            continue
        bound -= closing
        if bound < 0.0 and not np.any(np.abs(pair.a) > _NULL_ROW):
            continue  # no joint moves this distance
        np.negative(pair.a, out=A[k])
        rate = (fastest_rate(A[k], (pair.link, pair.part))
                if fastest_rate is not None and bound < 0.0 else None)
        if rate is not None:
            u[k] = max(bound, rate)
        elif bound >= 0.0 and zero_in_box:  # the box's fastest rate is <= 0 <= bound
            u[k] = bound
        else:
            u[k] = eased(bound, float(np.minimum(A[k] * x_lower, A[k] * x_upper).sum()),
                         easing)
        k += 1
    return k


def distance_log(q: np.ndarray, vehicle_pose: np.ndarray, board: Board = None
                 ) -> dict[str, np.ndarray]:
    """Along a run (K samples of the robot's positions ``q`` (K x 9) and the vehicle's true
    [x, y, yaw] ``vehicle_pose`` (K x 3)): ``robot_target_distance_m`` (every robot link
    against the vehicle) and ``self_distance_m`` (the arm from the forearm on against the
    chassis), each (K,); ``board``: the vehicle's (:data:`~dt2c_drake.models.Board`)."""
    model = CollisionModel((BASE_FRAME, "ur_shoulder_link", "ur_upper_arm_link", *ARM_LINKS),
                           board)
    target, own = np.empty(len(q)), np.empty(len(q))
    for k, (q_k, pose_k) in enumerate(zip(q, vehicle_pose, strict=True)):
        model.set_state(q_k, None, pose_k)
        least = model.closest()
        target[k], own[k] = least["target"], least["base"]
    return {"robot_target_distance_m": target, "self_distance_m": own}
