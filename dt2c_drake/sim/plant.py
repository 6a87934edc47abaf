"""The simulated station: MultibodyPlant + SceneGraph with the velocity-controlled
RB-KAIROS + UR5e and the target vehicle following its trajectory.

Like the real robot, the robot is velocity controlled (Sec. IV): ``velocity_command`` takes
[v_x, v_y] of the base in {B} and its yaw rate (a ``cmd_vel``), then the six UR5e joint rates
(a ``speedj``). PD drives on the plant's joints realise it: the base joints are velocity
loops acting on the real chassis inertia, so a command is followed with a first-order lag,
not teleported; the arm joints track the integrated command with a stiff PD, like the UR
controller's ``speedj``; arm gravity is compensated (gravity off for the robot). The target's
virtual x, y, yaw joints track its :class:`~dt2c_drake.sim.trajectory.TargetTrajectory` with a
stiff PD on [pose, rates]. Like MoveIt Servo, the robot's side of the interface has a
watchdog: a command older than a timeout is stale, and the robot then brakes to rest
(:func:`command_watchdog`); drive the station with :func:`connect_command`.

Every drive is a PD, tau = kp (q_d - q) + kd (v_d - v), split in two (:func:`add_drives`):
the -kd v part is the joint's viscous damping, which the discrete plant integrates implicitly
(stable for any kd, like SAP's implicit PD), and kp (q_d - q) + kd v_d is the actuation, from
C++ primitives. Without PD constraints SAP has nothing to solve when nothing touches: a
plant step costs about 33 us instead of 85 with Drake's PD-controlled actuators (measured).
"""

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
from pydrake import math as pydrake_math
from pydrake.common.value import AbstractValue
from pydrake.geometry import CollisionFilterDeclaration, SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.symbolic import (
    Expression,
    MakeVectorVariable,
    Variable,
    if_then_else,
    logical_and,
)
from pydrake.symbolic import max as symbolic_max
from pydrake.symbolic import min as symbolic_min
from pydrake.systems.framework import (
    BasicVector,
    Context,
    Diagram,
    DiagramBuilder,
    InputPort,
    LeafSystem,
    OutputPort,
)
from pydrake.systems.primitives import (
    AffineSystem,
    MatrixGain,
    Multiplexer,
    PassThrough,
    SymbolicVectorSystem,
    TrajectorySource,
)
from pydrake.trajectories import PiecewisePolynomial

from dt2c_drake.models import (
    ARM_JOINTS,
    BASE_JOINTS,
    BASE_YAW,
    CAMERA_FRAME,
    N_ARM,
    N_BASE,
    TARGET_FRAME,
    TARGET_JOINTS,
    N,
    add_robot,
    add_target,
)
from dt2c_drake.params import BaseAccelerationLimits, RobotParams, paper_params
from dt2c_drake.sim.scenario import Scenario
from dt2c_drake.sim.trajectory import TargetTrajectory

# Sampling of the target's trajectory for its driver's spline.
_TARGET_SAMPLE_S = 0.01


@dataclasses.dataclass(frozen=True)
class DriveGains:
    """PD gains of the simulated drives (ours: chosen to model the real robot's response).
    Ordered as the joints: base x, y, yaw; arm; target x, y, yaw."""

    # Base: pure velocity loops (kp = 0), kd = inertia / tau with tau = 0.1 s: a first-order
    # lag. Measured by `dt2c bench plant`: 90 % of a step in about 0.24 s, no overshoot, no
    # steady-state error; while turning and translating at once the world-frame loops need a
    # velocity error to supply the centripetal force (a few % at 0.3 rad/s). A PI loop
    # (kp > 0) removes that error but overshoots a step by 12 % with a slow tail.
    base_kd_linear: float = 1260.0     # N s / m   (about 126 kg moved by the x, y joints)
    base_kd_yaw: float = 190.0         # N m s / rad (about 19 kg m^2 about the yaw axis)
    base_kp_linear: float = 0.0
    base_kp_yaw: float = 0.0
    arm_kp: float = 2000.0             # N m / rad (drake-facts: follows 0.5 rad/s within 2e-3)
    arm_kd: float = 200.0              # N m s / rad
    # Target: stiff, about critically damped PD with velocity feedforward; it follows its path
    # within 0.5 mm (`dt2c bench plant`; tests/test_plant.py asks 1 mm). Ten times stiffer
    # gives 0.06 mm (measured): the explicit kp part is far inside its stability bound.
    target_kp_linear: float = 1.0e5
    target_kd_linear: float = 5.0e3
    target_kp_yaw: float = 1.0e4
    target_kd_yaw: float = 5.0e2

    def robot(self) -> tuple[np.ndarray, np.ndarray]:
        """(kp, kd) of the robot's 9 joints."""
        kp = [self.base_kp_linear, self.base_kp_linear, self.base_kp_yaw] + [self.arm_kp] * N_ARM
        kd = [self.base_kd_linear, self.base_kd_linear, self.base_kd_yaw] + [self.arm_kd] * N_ARM
        return np.array(kp), np.array(kd)

    def target(self) -> tuple[np.ndarray, np.ndarray]:
        """(kp, kd) of the target's 3 joints."""
        return (np.array([self.target_kp_linear, self.target_kp_linear, self.target_kp_yaw]),
                np.array([self.target_kd_linear, self.target_kd_linear, self.target_kd_yaw]))


def base_command_to_joint_rates(command: Sequence, yaw: float | Expression) -> list:
    """Maps a command [v_x^B, v_y^B, yaw rate, arm rates] to joint rates of the plant's
    world-frame virtual joints: [xdot, ydot] = R_z(yaw) [v_x^B, v_y^B]. Floats, or pydrake
    symbolic expressions (:func:`velocity_interface` is built from it; pydrake.math's cos
    and sin take both)."""
    c, s = pydrake_math.cos(yaw), pydrake_math.sin(yaw)
    v_x, v_y, *rest = command
    return [c * v_x - s * v_y, s * v_x + c * v_y, *rest]


def base_acceleration_limiter(period: float, limits: BaseAccelerationLimits
                              ) -> SymbolicVectorSystem:
    """The base controller's acceleration limits on the command (a discrete C++ system of
    ``period``): input and output ``velocity_command`` (9), state the base's limited
    [v_x^B, v_y^B, yaw rate] (3), zero at the start.

    Each period the base's commanded rates move toward the input by at most ``period``
    times their limit: ``linear_acceleration`` while the speed along x or y grows,
    ``linear_deceleration`` while it falls (or changes sign), ``yaw_acceleration`` either
    way; the arm's rates pass unchanged. A non-finite command is passed on (the interface
    then stops the robot) and the state restarts from rest."""
    u = MakeVectorVariable(N, "u")
    s = MakeVectorVariable(N_BASE, "s")
    finite = logical_and(*(abs(value) < math.inf for value in u))
    steps = [(period * limits.linear_acceleration, period * limits.linear_deceleration)] * 2
    steps.append((period * limits.yaw_acceleration,) * 2)
    limited = []
    for s_i, u_i, (speed_up, slow_down) in zip(s, u[:N_BASE], steps, strict=True):
        change = u_i - s_i
        step = if_then_else(s_i * change >= 0.0, speed_up, slow_down)  # from rest: up
        limited.append(s_i + symbolic_min(symbolic_max(change, -step), step))
    return SymbolicVectorSystem(
        state=s, input=u, dynamics=[if_then_else(finite, v, 0.0) for v in limited],
        output=[*[if_then_else(finite, v, u_i) for v, u_i in zip(limited, u, strict=False)],
                *u[N_BASE:]],
        time_period=period)


def command_watchdog(period: float, robot: RobotParams) -> SymbolicVectorSystem:
    """The robot's watchdog on its command (like MoveIt Servo's incoming-command timeout; a
    discrete C++ system of ``period``): input [``velocity_command`` (9), ``command_time``
    (1)], output the command to follow (9), state the last output (9), zero at the start.

    While t - command_time <= ``robot.command_watchdog.timeout_s`` the command is fresh and
    passes unchanged, in the same step (so that a fault-free run is the run without it).
    Once stale, each rate moves from its last output toward zero by ``period`` times its
    deceleration limit per period and stays there: the base's x, y at
    ``base_acceleration_limits.linear_deceleration``, its yaw at ``yaw_acceleration``, the
    arm's joints at ``command_watchdog.arm_deceleration``. A non-finite command is passed on,
    fresh or braked (the interface then stops the robot). One expression per rate serves as
    output and next state (no finiteness test: a symbolic system costs per operation)."""
    base, watchdog = robot.base_acceleration_limits, robot.command_watchdog
    t = Variable("t")
    u = MakeVectorVariable(N + 1, "u")  # [velocity_command, command_time]
    s = MakeVectorVariable(N, "s")
    fresh = t - u[N] <= watchdog.timeout_s
    decelerations = ([base.linear_deceleration] * 2 + [base.yaw_acceleration]
                     + [watchdog.arm_deceleration] * N_ARM)
    output = [if_then_else(fresh, u_i, s_i - symbolic_min(symbolic_max(s_i, -period * a),
                                                          period * a))
              for u_i, s_i, a in zip(u[:N], s, decelerations, strict=True)]
    return SymbolicVectorSystem(time=t, state=s, input=u, dynamics=output, output=output,
        time_period=period)


def velocity_interface(period: float, q0: np.ndarray,
                       base_limits: BaseAccelerationLimits | None = None,
                       watchdog: RobotParams | None = None) -> Diagram:
    """The robot's velocity interface: turns ``velocity_command`` (9) into the robot drives'
    desired state ``desired_state`` = [q_des (9), v_des (9)] (:func:`add_drives`; joint
    order) every ``period`` (the control period: the command changes no faster), reading the
    measured yaw from ``robot_state`` (18). With ``watchdog`` (the robot's parameters) the
    command first passes :func:`command_watchdog`, which reads ``command_time`` (1, the time
    the command was computed; without the watchdog the input is accepted and ignored); then,
    with ``base_limits``, the base controller's acceleration limits
    (:func:`base_acceleration_limiter`).

    v_des is the command mapped to joint rates at the measured yaw
    (:func:`base_command_to_joint_rates`); q_des integrates it from ``q0`` (used by the
    joints whose kp > 0: the arm). A command or yaw with a NaN or inf stops the robot
    (v_des = 0, q_des held) rather than poisoning q_des.

    A C++ sub-diagram: a ``MatrixGain`` picks the yaw out of ``robot_state``, a stateless
    ``SymbolicVectorSystem`` maps [command, yaw] to the joint rates, and a discrete
    ``AffineSystem`` holds x = [q_des - q0, v_des] (zero at the start, so that no context
    needs setting): x_next = [x_q + period qdot; qdot], output [x_q + q0; x_v]. Only the
    rotation is symbolic (Drake evaluates a symbolic system through a hash map of its
    variables): 6 us per control period alone, against 9.5 with the whole update symbolic
    and 18.4 in Python (measured; docs/performance.md, "Design choices and their cost")."""
    q0 = np.asarray(q0, dtype=float)
    u = MakeVectorVariable(N + 1, "u")  # [velocity_command, yaw]
    command, yaw = u[:N], u[N]
    finite = logical_and(*(abs(value) < math.inf for value in [*command, yaw]))
    qdot = [if_then_else(finite, rate, 0.0)
            for rate in base_command_to_joint_rates(command, yaw)]
    identity, zero = np.eye(N), np.zeros((N, N))
    yaw_row = np.zeros((1, 2 * N))
    yaw_row[0, BASE_YAW] = 1.0
    sub = DiagramBuilder()
    yaw_of_state = sub.AddNamedSystem("yaw", MatrixGain(yaw_row))
    inputs = sub.AddNamedSystem("command_and_yaw", Multiplexer([N, 1]))
    rates = sub.AddNamedSystem("joint_rates", SymbolicVectorSystem(input=u, output=qdot))
    integrator = sub.AddNamedSystem("integrate_command", AffineSystem(
        A=np.block([[identity, zero], [zero, zero]]), B=np.vstack([period * identity, identity]),
        f0=np.zeros(2 * N), C=np.eye(2 * N), D=np.zeros((2 * N, N)),
        y0=np.concatenate([q0, np.zeros(N)]), time_period=period))
    sub.Connect(yaw_of_state.get_output_port(), inputs.get_input_port(1))
    sub.Connect(inputs.get_output_port(), rates.get_input_port())
    sub.Connect(rates.get_output_port(), integrator.get_input_port())
    command_in = inputs.get_input_port(0)  # where the command goes next, built backwards
    if base_limits is not None:
        limiter = sub.AddNamedSystem("base_acceleration_limits",
                                     base_acceleration_limiter(period, base_limits))
        sub.Connect(limiter.get_output_port(), command_in)
        command_in = limiter.get_input_port()
    if watchdog is None:
        sub.ExportInput(command_in, "velocity_command")
        sub.ExportInput(sub.AddNamedSystem("command_time_ignored", PassThrough(1))
                        .get_input_port(), "command_time")
    else:
        dog = sub.AddNamedSystem("command_watchdog", command_watchdog(period, watchdog))
        command_and_time = sub.AddNamedSystem("command_and_time", Multiplexer([N, 1]))
        sub.Connect(command_and_time.get_output_port(), dog.get_input_port())
        sub.Connect(dog.get_output_port(), command_in)
        sub.ExportInput(command_and_time.get_input_port(0), "velocity_command")
        sub.ExportInput(command_and_time.get_input_port(1), "command_time")
    sub.ExportInput(yaw_of_state.get_input_port(), "robot_state")
    sub.ExportOutput(integrator.get_output_port(), "desired_state")
    return sub.Build()


def target_driver(trajectory: TargetTrajectory, duration_s: float) -> TrajectorySource:
    """The target vehicle's desired state [pose, rates] as a C++ ``TrajectorySource``: a
    cubic Hermite spline through the trajectory's poses and rates every 10 ms (exact to the
    sampling). (A Python driver costs 8 us + a callback per step. With SAP's implicit PD the
    samples need to lead by one plant step; with the split drives they lead by none: 0.9 mm
    worst error, against 1.6 mm with a one-step lead, measured.)"""
    times = np.arange(0.0, duration_s + _TARGET_SAMPLE_S + 1e-9, _TARGET_SAMPLE_S)
    samples = [trajectory.state(t) for t in times]
    spline = PiecewisePolynomial.CubicHermite(
        times, np.column_stack([s.pose for s in samples]),
        np.column_stack([s.velocity for s in samples]))
    return TrajectorySource(spline, output_derivative_order=1)


class GroundTruth(LeafSystem):
    """The true poses the metrics use (the paper's Vicon): ``X_WC``, ``X_WT``, ``X_WB`` as
    RigidTransforms and ``V_WT`` = [omega; v] of {T} in {W} (6). Pulled only by consumers
    at their own rates (camera-rate detector, logger)."""

    def __init__(self, plant: MultibodyPlant, robot: ModelInstanceIndex,
                 target: ModelInstanceIndex, base_frame: str) -> None:
        super().__init__()
        camera = plant.GetFrameByName(CAMERA_FRAME, robot)
        target_frame = plant.GetFrameByName(TARGET_FRAME, target)
        base = plant.GetFrameByName(base_frame, robot)
        self._camera = (int(camera.body().index()), camera.GetFixedPoseInBodyFrame())
        self._target = (int(target_frame.body().index()), target_frame.GetFixedPoseInBodyFrame())
        self._base = (int(base.body().index()), base.GetFixedPoseInBodyFrame())
        self.body_poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()]))
        self.body_spatial_velocities = self.DeclareAbstractInputPort(
            "body_spatial_velocities", AbstractValue.Make([SpatialVelocity()]))
        self.X_WC = self._declare_pose_output("X_WC", self._camera)
        self.X_WT = self._declare_pose_output("X_WT", self._target)
        self.X_WB = self._declare_pose_output("X_WB", self._base)
        self.V_WT = self.DeclareVectorOutputPort("V_WT", 6, self._calc_V_WT)

    def _declare_pose_output(self, name: str, frame: tuple[int, RigidTransform]) -> OutputPort:
        body, X_BF = frame

        def calc(context: Context, output: AbstractValue) -> None:
            output.set_value(self.body_poses.Eval(context)[body] @ X_BF)

        return self.DeclareAbstractOutputPort(
            name, lambda: AbstractValue.Make(RigidTransform()), calc)

    def _calc_V_WT(self, context: Context, output: BasicVector) -> None:
        body, X_BT = self._target
        X_WBody = self.body_poses.Eval(context)[body]
        V_WBody = self.body_spatial_velocities.Eval(context)[body]
        V_WT = V_WBody.Shift(X_WBody.rotation() @ X_BT.translation())
        output.SetFromVector(V_WT.get_coeffs())


@dataclasses.dataclass
class Station:
    """Handles to what :func:`add_station` built (ports to connect, systems to query)."""

    plant: MultibodyPlant
    scene_graph: SceneGraph
    robot: ModelInstanceIndex
    target: ModelInstanceIndex
    velocity_interface: Diagram
    target_driver: TrajectorySource
    ground_truth: GroundTruth
    velocity_command: InputPort
    command_time: InputPort  # the time velocity_command was computed (the watchdog's)
    robot_state: OutputPort
    q0: np.ndarray


def robot_initial_positions(scenario: Scenario) -> np.ndarray:
    """q0 (9) of the robot: the scenario's (seed-perturbed) base pose and arm configuration."""
    return np.concatenate([scenario.perturbed_base_pose(), scenario.robot.arm_q])


def add_station(builder: DiagramBuilder, scenario: Scenario,
                gains: DriveGains = DriveGains()) -> Station:
    """Adds the plant (discrete SAP), scene graph, robot and target to ``builder``, with the
    robot's velocity interface and the target's driver; sets their initial positions. The
    station's ``velocity_command`` and ``command_time`` are left for the caller to connect
    (:func:`connect_command`)."""
    # Point contact: the models carry no hydroelastic properties, and the fallback's
    # per-step checks cost about a third of a plant step. Output ports computed from the
    # state when read, not sampled at every step: the sampling computes every output (contact
    # results, reaction forces) each step; nothing here reads what differs.
    config = MultibodyPlantConfig(time_step=scenario.plant_step_s,
                                  discrete_contact_approximation="sap", contact_model="point",
                                  use_sampled_output_ports=False)
    plant, scene_graph = AddMultibodyPlant(config, builder)
    # Robot-target contact is simulated only if asked: it never happens in the paper's
    # experiments. Without it the models get no collision geometry at all: a plant with
    # collision geometry queries SceneGraph every step, and SceneGraph then moves every
    # geometry of the renderer too (85 us per step with the VTK camera, measured), even
    # with every pair filtered out.
    contact = scenario.robot_target_contact
    robot = add_robot(plant, collision=contact)
    target = add_target(plant, collision=contact, board=scenario.target.board)
    for instance in (robot, target):
        plant.set_gravity_enabled(instance, False)  # robot: gravity compensation
    robot_kp, robot_kd = gains.robot()
    target_kp, target_kd = gains.target()
    _set_joint_damping(plant, robot, BASE_JOINTS + ARM_JOINTS, robot_kd)
    _set_joint_damping(plant, target, TARGET_JOINTS, target_kd)
    plant.Finalize()
    if contact:
        _filter_self_collisions(plant, scene_graph, robot)

    q0 = robot_initial_positions(scenario)
    trajectory = scenario.target.trajectory()
    plant.SetDefaultPositions(robot, q0)
    plant.SetDefaultPositions(target, trajectory.state(0.0).pose)

    base_limits = (paper_params().robot.base_acceleration_limits
                   if scenario.robot.base_acceleration_limits else None)
    watchdog = paper_params().robot if scenario.robot.command_watchdog else None
    interface = builder.AddNamedSystem("velocity_interface", velocity_interface(
        scenario.control_period_s, q0, base_limits, watchdog))
    driver = builder.AddNamedSystem("target_driver", target_driver(
        trajectory, scenario.duration_s))
    truth = builder.AddNamedSystem("ground_truth", GroundTruth(plant, robot, target, "base_link"))
    robot_drives = add_drives(builder, plant, robot, BASE_JOINTS + ARM_JOINTS, robot_kp,
                              "robot_drives")
    target_drives = add_drives(builder, plant, target, TARGET_JOINTS, target_kp, "target_drives")
    builder.Connect(plant.get_state_output_port(robot), interface.GetInputPort("robot_state"))
    builder.Connect(interface.GetOutputPort("desired_state"),
                    robot_drives.GetInputPort("desired_state"))
    builder.Connect(driver.get_output_port(), target_drives.GetInputPort("desired_state"))
    builder.Connect(plant.get_body_poses_output_port(), truth.body_poses)
    builder.Connect(plant.get_body_spatial_velocities_output_port(),
                    truth.body_spatial_velocities)
    return Station(plant=plant, scene_graph=scene_graph, robot=robot, target=target,
                   velocity_interface=interface, target_driver=driver, ground_truth=truth,
                   velocity_command=interface.GetInputPort("velocity_command"),
                   command_time=interface.GetInputPort("command_time"),
                   robot_state=plant.get_state_output_port(robot), q0=q0)


def connect_command(builder: DiagramBuilder, station: Station, velocity_command: OutputPort,
                    command_time: OutputPort | None = None) -> None:
    """Drives ``station`` with ``velocity_command`` computed at ``command_time`` (a
    controller's). Without ``command_time`` the command is taken as new at every instant (a
    clock feeds the time): for an open-loop source, such as a constant command, that the
    watchdog must never stop. One call makes both connections, so that neither is forgotten
    (with the watchdog on, a station whose ``command_time`` is left unconnected fails at its
    first step rather than run unwatched)."""
    if command_time is None:
        t = Variable("t")
        command_time = builder.AddNamedSystem(
            "command_clock", SymbolicVectorSystem(time=t, output=[t])).get_output_port()
    builder.Connect(velocity_command, station.velocity_command)
    builder.Connect(command_time, station.command_time)


def _set_joint_damping(plant: MultibodyPlant, instance: ModelInstanceIndex,
                       joints: tuple[str, ...], kd: np.ndarray) -> None:
    """The -kd v part of the drives: viscous joint damping (before ``Finalize``). The plant
    clamps the actuation to the actuators' effort limits, but the actuation of a split drive
    holds kd v_d, which the damping cancels: the limits are lifted (the net drive torques
    stay inside them in the scenarios, measured: docs/robot.md, "The split drive against
    Drake's PD-controlled actuators")."""
    for name, d in zip(joints, kd, strict=True):
        plant.GetJointByName(name, instance).set_default_damping(float(d))
        plant.GetJointActuatorByName(name, instance).set_effort_limit(np.inf)


def add_drives(builder: DiagramBuilder, plant: MultibodyPlant, instance: ModelInstanceIndex,
               joints: tuple[str, ...], kp: np.ndarray, name: str) -> Diagram:
    """The rest of the drives of ``instance``'s ``joints``: a C++ sub-diagram with inputs
    ``state`` [q, v] (wired here to the plant) and ``desired_state`` [q_d, v_d], whose output,
    wired to the plant's actuation, is kp (q_d - q) + kd v_d, kd being the joints' damping
    (:func:`_set_joint_damping`: one place for kd). The SDF's parser made one actuator per
    joint, in joint order."""
    n = len(joints)
    kd = [plant.GetJointByName(j, instance).default_damping() for j in joints]
    # [q, v, q_d, v_d] -> kp (q_d - q) + kd v_d
    D = np.hstack([-np.diag(kp), np.zeros((n, n)), np.diag(kp), np.diag(kd)])
    sub = DiagramBuilder()
    mux = sub.AddNamedSystem("state_and_desired", Multiplexer([2 * n, 2 * n]))
    pd = sub.AddNamedSystem("pd", MatrixGain(D))
    sub.Connect(mux.get_output_port(), pd.get_input_port())
    sub.ExportInput(mux.get_input_port(0), "state")
    sub.ExportInput(mux.get_input_port(1), "desired_state")
    sub.ExportOutput(pd.get_output_port(), "actuation")
    drives = builder.AddNamedSystem(name, sub.Build())
    builder.Connect(plant.get_state_output_port(instance), drives.GetInputPort("state"))
    builder.Connect(drives.GetOutputPort("actuation"), plant.get_actuation_input_port(instance))
    return drives


def _filter_self_collisions(plant: MultibodyPlant, scene_graph: SceneGraph,
                            robot: ModelInstanceIndex) -> None:
    """The paper's controller has no self-collision avoidance (its future work): the robot's
    links may not push each other in simulation either."""
    bodies = [plant.get_body(i) for i in plant.GetBodyIndices(robot)]
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeWithin(plant.CollectRegisteredGeometries(bodies)))
