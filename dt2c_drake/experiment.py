"""One experiment run: the whole diagram of the paper's pipeline, simulated and logged.

camera (rendered or projected) -> MarkerDetector -> TargetPredictor (APVS) or
WorldTargetPredictor with the base's Odometry (IPVS) -> AdaptivePbvs -> WholeBodyController
-> station (velocity-controlled robot, moving target),
plus the Meshcat visualizer and the :class:`~dt2c_drake.analysis.run_log.RunLog` of every
signal the metrics need (ground truth from the plant: the paper's Vicon).
"""

import dataclasses
import logging
import math
import time
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, LeafSystem

from dt2c_drake.analysis.metrics import run_summary
from dt2c_drake.analysis.run_log import LOG_RATE_HZ, ControlLog, RunLog
from dt2c_drake.control.collision import distance_log
from dt2c_drake.control.controller import WholeBodyController
from dt2c_drake.control.detectability import DetectabilityLimits
from dt2c_drake.control.kinematics import ControllerKinematics
from dt2c_drake.control.pbvs import AdaptivePbvs
from dt2c_drake.drake_failure import is_drake_failure
from dt2c_drake.estimation.measurement import GoalMeasurement
from dt2c_drake.estimation.predictor import TargetPredictor
from dt2c_drake.estimation.world_predictor import WorldTargetPredictor
from dt2c_drake.models import Board
from dt2c_drake.params import paper_params
from dt2c_drake.sim.camera import CAMERA_MODES, add_target_sensing
from dt2c_drake.sim.odometry import Odometry
from dt2c_drake.sim.plant import Station, add_station, connect_command
from dt2c_drake.sim.scenario import Scenario, parse_strategy
from dt2c_drake.sim.visualization import Playback

log = logging.getLogger(__name__)


@dataclasses.dataclass
class Experiment:
    """A built run: the diagram and handles to its systems."""

    scenario: Scenario
    diagram: Diagram
    station: Station
    detector: LeafSystem
    predictor: TargetPredictor | WorldTargetPredictor | None
    pbvs: AdaptivePbvs
    controller: WholeBodyController
    run_log: RunLog
    playback: Playback | None
    control_log: ControlLog | None = None
    odometry: Odometry | None = None


def _connect_measurement(builder: DiagramBuilder, detector: LeafSystem, goal: GoalMeasurement,
                         consumer: LeafSystem) -> None:
    """The detector's measurement into ``consumer``'s TargetMeasurementInputs ports."""
    if consumer.HasInputPort("goal"):
        builder.Connect(goal.goal, consumer.GetInputPort("goal"))
    for name in ("valid", "measurement_time", "X_CT"):
        if consumer.HasInputPort(name):
            builder.Connect(detector.GetOutputPort(name), consumer.GetInputPort(name))


def build_experiment(scenario: Scenario, meshcat: Meshcat | None = None,
                     visualize: bool = False, control_log: bool = False) -> Experiment:
    """Builds the whole diagram of ``scenario`` (its strategy, camera mode, seed and faults).

    ``visualize`` (or a given ``meshcat``) adds a recording Meshcat visualizer;
    ``control_log`` a :class:`~dt2c_drake.analysis.run_log.ControlLog` of every control
    period."""
    builder = DiagramBuilder()
    station = add_station(builder, scenario)
    truth = station.ground_truth
    detector = add_target_sensing(builder, scenario.camera_mode, scenario.vision(),
                                  X_WC=truth.X_WC, X_WT=truth.X_WT, plant=station.plant,
                                  scene_graph=station.scene_graph,
                                  faults=scenario.frame_faults())
    rate = scenario.control_rate_hz
    strategy = scenario.strategy

    X_TCstar = scenario.X_TCstar()

    # X_CC* once per measurement, and the robot's kinematics once per control period, for
    # the predictor, the PBVS and the controller.
    goal = builder.AddNamedSystem("goal_measurement", GoalMeasurement(X_TCstar))
    builder.Connect(detector.GetOutputPort("X_CT"), goal.X_CT)
    kinematics = builder.AddNamedSystem("controller_kinematics", ControllerKinematics())
    builder.Connect(station.robot_state, kinematics.robot_state)
    robot = kinematics.robot_kinematics
    predictor = None
    recovery = paper_params().pbvs.recovery if scenario.loss_policy == "recover" else None
    avoid = scenario.whole_body.collision_avoidance
    pbvs = builder.AddNamedSystem("adaptive_pbvs", AdaptivePbvs(
        strategy.servo, rate, robot.C_t_E, recovery=recovery, target_motion=avoid,
        X_TCstar=X_TCstar, board=scenario.target.board))
    odometry, model = None, None  # the predictor's model output (logged)
    if strategy.servo == "apvs":
        predictor = builder.AddNamedSystem("target_predictor", TargetPredictor(
            scenario.camera.period_s, frame_offset_s=detector.release_offset_s))
        _connect_measurement(builder, detector, goal, predictor)
        model = predictor.xi
        builder.Connect(model, pbvs.GetInputPort("xi"))
    elif strategy.servo == "ipvs":
        odometry = builder.AddNamedSystem("odometry", Odometry(
            scenario.control_period_s, scenario.robot.odometry, scenario.seed))
        builder.Connect(station.robot_state, odometry.robot_state)
        predictor = builder.AddNamedSystem("world_target_predictor", WorldTargetPredictor(
            scenario.camera.period_s, detector.release_offset_s,
            scenario.detector.latency_s + scenario.faults.extra_latency_s,
            board=scenario.target.board))
        _connect_measurement(builder, detector, goal, predictor)
        builder.Connect(kinematics.kinematics, predictor.kinematics)
        for consumer in (predictor, pbvs):
            builder.Connect(odometry.x_OB, consumer.GetInputPort("x_OB"))
        model = predictor.vehicle
        builder.Connect(model, pbvs.GetInputPort("vehicle"))
    controller = builder.AddNamedSystem("whole_body_controller", WholeBodyController(
        strategy.controller, rate, loss_policy=scenario.loss_policy,
        reference_scaling=scenario.whole_body.reference_scaling,
        hmc_form=scenario.whole_body.hmc_form, kinematics=robot, X_TCstar=X_TCstar,
        limits=DetectabilityLimits.from_vision(scenario.vision()),
        collision=paper_params().collision if avoid else None, board=scenario.target.board,
        move_base=scenario.whole_body.move_base, stalls=scenario.faults.stall_intervals()))
    _connect_measurement(builder, detector, goal, pbvs)
    _connect_measurement(builder, detector, goal, controller)
    builder.Connect(kinematics.kinematics, pbvs.GetInputPort("kinematics"))
    builder.Connect(kinematics.kinematics, controller.GetInputPort("kinematics"))
    builder.Connect(pbvs.GetOutputPort("B_v_E"), controller.GetInputPort("B_v_E"))
    builder.Connect(pbvs.GetOutputPort("tracking"), controller.GetInputPort("tracking"))
    if avoid:
        builder.Connect(pbvs.GetOutputPort("v_WT"), controller.GetInputPort("v_WT"))
    connect_command(builder, station, controller.GetOutputPort("velocity_command"),
                    controller.GetOutputPort("command_time"))

    run_log = RunLog(builder, scenario, station, {
        **{name: detector.GetOutputPort(name)
           for name in ("valid", "measurement_time", "num_markers")},
        "B_v_E": pbvs.GetOutputPort("B_v_E"), "servo_phase": pbvs.GetOutputPort("phase"),
        "velocity_command": controller.GetOutputPort("velocity_command"),
        "qp_failures": controller.GetOutputPort("failures"),
        "qp_info": controller.GetOutputPort("qp_info"),
        **({} if model is None else {"predictor_model": model}),
        **({} if odometry is None else {"x_OB": odometry.x_OB})})

    commands = (ControlLog(builder, station, controller, scenario.control_period_s)
                if control_log else None)
    playback = None
    if visualize or meshcat is not None:
        playback = Playback(builder, station.scene_graph, meshcat)
    diagram = builder.Build()
    diagram.set_name(f"dt2c_{scenario.name}_{strategy.name}_{scenario.camera_mode}")
    return Experiment(scenario, diagram, station, detector, predictor, pbvs, controller,
                      run_log, playback, commands, odometry)


@dataclasses.dataclass
class RunResult:
    """A simulated run: its log, the wall-clock time and the process's CPU time (every thread:
    with the rendered camera the renderer's threads too) of the simulation itself, the
    simulated time reached, and the error that ended it early (None: it ran to the end)."""

    log: dict[str, np.ndarray]
    wall_s: float
    sim_s: float
    error: str | None = None
    cpu_s: float = math.nan
    playback: Path | None = None  # the playback HTML written (None: not asked for, or failed)
    context: Context | None = None  # the diagram's context at the end (its final state)
    control: dict[str, np.ndarray] | None = None  # the ControlLog's arrays, if it was built

    @property
    def cores_used(self) -> float:
        """CPU time per wall-clock second: about 1 for a single-threaded run (the projected
        camera) that had a core to itself, also when the host's other tenants slowed that
        core; less when it waited for a core; more with the renderer's threads."""
        return self.cpu_s / self.wall_s


def simulate(experiment: Experiment, duration_s: float | None = None,
             record: str | Path | None = None, realtime_rate: float = 0.0) -> RunResult:
    """Simulates the experiment for ``duration_s`` (default: the scenario's).

    A failure inside the simulation (e.g. the physics solver, or one of Drake's own checks:
    :mod:`dt2c_drake.drake_failure`) ends the run early; the log up to there is kept and the
    error is reported in the result, never lost. A playback that cannot be written
    (``record``) is logged and left out of the result (``playback`` None); the run is kept."""
    duration_s = experiment.scenario.duration_s if duration_s is None else duration_s
    simulator = Simulator(experiment.diagram)
    simulator.set_target_realtime_rate(realtime_rate)
    simulator.Initialize()
    error = None
    start, start_cpu = time.perf_counter(), time.process_time()
    try:
        simulator.AdvanceTo(duration_s)
    except (RuntimeError, SystemExit) as exc:
        if isinstance(exc, SystemExit) and not is_drake_failure(exc):
            raise
        error = f"simulation stopped at t = {simulator.get_context().get_time():.3f} s: {exc}"
        log.error(error.splitlines()[0])
    wall, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    playback = None
    if record is not None and experiment.playback is not None:
        try:
            playback = experiment.playback.save(record)
            log.info("playback saved to %s", playback)
        except OSError as exc:  # the run itself is kept
            log.error("could not save the playback to %s: %s", record, exc)
    context = simulator.get_context()
    control = None if experiment.control_log is None else experiment.control_log.arrays(context)
    return RunResult(experiment.run_log.arrays(context), wall, context.get_time(), error, cpu,
                     playback, context, control)


def configure(scenario: Scenario, strategy: str | None = None, seed: int | None = None,
              camera: str | None = None, duration_s: float | None = None,
              renderer: str | None = None) -> Scenario:
    """A copy of ``scenario`` with the command line's overrides (None: keep), checked as a
    scenario file is (:meth:`Scenario.validate`): an override out of range raises ConfigError
    naming its key and value."""
    scenario = dataclasses.replace(scenario)
    if renderer is not None:
        scenario.camera = dataclasses.replace(scenario.camera, renderer=renderer)
    if strategy is not None:
        scenario.strategy = parse_strategy(strategy)
    if seed is not None:
        scenario.seed = seed
    if camera is not None:
        if camera not in CAMERA_MODES:
            raise ValueError(f"unknown camera {camera!r} (valid: {', '.join(CAMERA_MODES)})")
        scenario.camera_mode = camera
    if duration_s is not None:
        scenario.duration_s = duration_s
    scenario.validate("command line")
    return scenario


def clearance_summary(log: dict[str, np.ndarray], board: Board = None) -> dict[str, float]:
    """``min_robot_target_distance_m`` and ``min_self_distance_m`` (the true poses' signed
    distances, :func:`~dt2c_drake.control.collision.distance_log`) and, with simulated
    contact, ``contact_time_s`` (the logged samples with a robot-target contact); ``board``:
    the vehicle's (:data:`~dt2c_drake.models.Board`)."""
    distances = distance_log(log["q"], log["target_q"], board)
    summary = {"min_robot_target_distance_m": float(distances["robot_target_distance_m"].min()),
               "min_self_distance_m": float(distances["self_distance_m"].min())}
    if "robot_target_contacts" in log:
        summary["contact_time_s"] = float(np.count_nonzero(log["robot_target_contacts"] > 0)
                                          / LOG_RATE_HZ)
    return summary


def run(scenario: Scenario, meshcat: Meshcat | None = None,
        record: str | Path | None = None, control_log: bool = False) -> tuple[RunResult, dict]:
    """Builds, simulates and scores one run; returns the result and its summary (the
    :func:`dt2c_drake.analysis.metrics.run_summary` figures plus wall-clock, CPU and simulated
    time; with contact simulated or collision avoidance, :func:`clearance_summary`'s).
    ``control_log``: :func:`build_experiment`'s (the result's ``control``)."""
    experiment = build_experiment(scenario, meshcat=meshcat, visualize=record is not None,
                                  control_log=control_log)
    result = simulate(experiment, record=record)
    summary = run_summary(result.log, reacquire=scenario.loss_policy == "recover")
    if scenario.robot_target_contact or scenario.whole_body.collision_avoidance:
        summary.update(clearance_summary(result.log, scenario.target.board))
    summary.update(scenario=scenario.name, strategy=scenario.strategy.name, seed=scenario.seed,
                   camera=scenario.camera_mode, renderer=scenario.renderer,
                   target_board=scenario.target.board,
                   wall_s=result.wall_s, cpu_s=result.cpu_s, sim_s=result.sim_s,
                   error=result.error)
    if result.error:
        summary["success"] = False
        summary["failure_reasons"].append(result.error.splitlines()[0])
    return result, summary
