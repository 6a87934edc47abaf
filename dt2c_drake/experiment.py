"""One experiment run: the whole diagram of the paper's pipeline, simulated and logged.

camera (rendered or projected) -> MarkerDetector -> TargetPredictor (APVS only) ->
AdaptivePbvs -> WholeBodyController -> station (velocity-controlled robot, moving target),
plus the Meshcat visualizer and a :class:`RunLogger` of every signal the metrics need
(ground truth from the plant: the paper's Vicon).
"""

import dataclasses
import logging
import time
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, LeafSystem

from dt2c_drake.camera import camera_info
from dt2c_drake.metrics import run_summary
from dt2c_drake.params import paper_params
from dt2c_drake.pbvs import AdaptivePbvs
from dt2c_drake.plant import Station, add_station
from dt2c_drake.predictor import TargetPredictor
from dt2c_drake.scenario import CAMERA_MODES, Scenario, parse_strategy
from dt2c_drake.vision import add_target_sensing, target_visibility
from dt2c_drake.visualization import Playback
from dt2c_drake.wholebody import WholeBodyController

log = logging.getLogger(__name__)

# Rate at which the logger samples the run (the metrics' time base).
LOG_RATE_HZ = 50.0


class RunLogger(LeafSystem):
    """Samples ground truth and the pipeline's signals at ``rate_hz`` into numpy rows.

    Publishing only (no state): the rows live in this object, one simulation per diagram.
    """

    def __init__(self, scenario: Scenario, rate_hz: float = LOG_RATE_HZ) -> None:
        super().__init__()
        pose = AbstractValue.Make(RigidTransform())
        self.X_WC = self.DeclareAbstractInputPort("X_WC", pose)
        self.X_WT = self.DeclareAbstractInputPort("X_WT", pose)
        self.X_WB = self.DeclareAbstractInputPort("X_WB", pose)
        self.target_state = self.DeclareVectorInputPort("target_state", 6)
        self.valid = self.DeclareVectorInputPort("valid", 1)
        self.measurement_time = self.DeclareVectorInputPort("measurement_time", 1)
        self.num_markers = self.DeclareVectorInputPort("num_markers", 1)
        self.B_v_E = self.DeclareVectorInputPort("B_v_E", 6)
        self.velocity_command = self.DeclareVectorInputPort("velocity_command", 9)
        self.qp_failures = self.DeclareVectorInputPort("qp_failures", 1)
        self._info = camera_info(scenario.camera)
        self._X_TCstar = RigidTransform(paper_params().frames.X_TCstar())
        self._rows: dict[str, list] = {}
        self._first_detection = np.inf
        self.DeclarePeriodicPublishEvent(1.0 / rate_hz, 0.0, self._publish)

    def _publish(self, context: Context) -> None:
        t = context.get_time()
        X_WC, X_WT = self.X_WC.Eval(context), self.X_WT.Eval(context)
        X_WCstar = X_WT @ self._X_TCstar
        in_image, n_visible = target_visibility(X_WC.inverse() @ X_WT, self._info)
        valid = self.valid.Eval(context)[0] > 0.5
        t_meas = self.measurement_time.Eval(context)[0]
        if valid:
            self._first_detection = min(self._first_detection, t_meas)
        age = t - t_meas if np.isfinite(self._first_detection) else np.inf
        row = {
            "t": t,
            "p_WC": X_WC.translation(), "R_WC": X_WC.rotation().matrix(),
            "p_WCstar": X_WCstar.translation(), "R_WCstar": X_WCstar.rotation().matrix(),
            "p_WT": X_WT.translation(), "p_WB": self.X_WB.Eval(context).translation(),
            "p_WV": np.r_[self.target_state.Eval(context)[:2], 0.0],
            "target_in_image": in_image, "markers_visible": n_visible,
            "detection_valid": valid, "markers_used": self.num_markers.Eval(context)[0],
            "detection_age_s": age,
            "B_v_E": self.B_v_E.Eval(context),
            "velocity_command": self.velocity_command.Eval(context),
            "qp_failures": self.qp_failures.Eval(context)[0],
        }
        for key, value in row.items():
            self._rows.setdefault(key, []).append(np.array(value, copy=True))

    def arrays(self) -> dict[str, np.ndarray]:
        """The run so far as arrays (K samples along the first axis)."""
        return {key: np.asarray(values) for key, values in self._rows.items()}


@dataclasses.dataclass
class Experiment:
    """A built run: the diagram and handles to its systems."""

    scenario: Scenario
    diagram: Diagram
    station: Station
    detector: LeafSystem
    predictor: TargetPredictor | None
    pbvs: AdaptivePbvs
    controller: WholeBodyController
    logger: RunLogger
    playback: Playback | None


def build_experiment(scenario: Scenario, meshcat: Meshcat | None = None,
                     visualize: bool = False) -> Experiment:
    """Builds the whole diagram of ``scenario`` (its strategy, camera mode and seed).

    ``visualize`` (or a given ``meshcat``) adds a recording Meshcat visualizer."""
    builder = DiagramBuilder()
    station = add_station(builder, scenario)
    truth = station.ground_truth
    detector = add_target_sensing(builder, scenario.camera_mode, scenario.vision(),
                                  X_WC=truth.X_WC, X_WT=truth.X_WT, plant=station.plant,
                                  scene_graph=station.scene_graph)
    rate = scenario.control_rate_hz
    strategy = scenario.strategy

    predictor = None
    pbvs = builder.AddNamedSystem("adaptive_pbvs", AdaptivePbvs(strategy.servo, rate))
    if strategy.servo == "apvs":
        predictor = builder.AddNamedSystem("target_predictor", TargetPredictor(rate))
        for name in ("X_CT", "valid", "measurement_time"):
            builder.Connect(detector.GetOutputPort(name), predictor.GetInputPort(name))
        for name in ("C_t_Cstar_kf", "C_v_Cstar_kf"):
            builder.Connect(predictor.GetOutputPort(name), pbvs.GetInputPort(name))
    controller = builder.AddNamedSystem(
        "whole_body_controller", WholeBodyController(strategy.controller, rate))
    for name in ("X_CT", "valid", "measurement_time"):
        builder.Connect(detector.GetOutputPort(name), pbvs.GetInputPort(name))
    for name in ("X_CT", "valid"):
        builder.Connect(detector.GetOutputPort(name), controller.GetInputPort(name))
    builder.Connect(station.robot_state, pbvs.GetInputPort("robot_state"))
    builder.Connect(station.robot_state, controller.GetInputPort("robot_state"))
    builder.Connect(pbvs.GetOutputPort("B_v_E"), controller.GetInputPort("B_v_E"))
    builder.Connect(controller.GetOutputPort("velocity_command"), station.velocity_command)

    logger = builder.AddNamedSystem("run_logger", RunLogger(scenario))
    for name in ("X_WC", "X_WT", "X_WB"):
        builder.Connect(truth.GetOutputPort(name), logger.GetInputPort(name))
    builder.Connect(station.plant.get_state_output_port(station.target), logger.target_state)
    for name in ("valid", "measurement_time", "num_markers"):
        builder.Connect(detector.GetOutputPort(name), logger.GetInputPort(name))
    builder.Connect(pbvs.GetOutputPort("B_v_E"), logger.B_v_E)
    builder.Connect(controller.GetOutputPort("velocity_command"), logger.velocity_command)
    builder.Connect(controller.GetOutputPort("failures"), logger.qp_failures)

    playback = None
    if visualize or meshcat is not None:
        playback = Playback(builder, station.scene_graph, meshcat)
    diagram = builder.Build()
    diagram.set_name(f"dt2c_{scenario.name}_{strategy.name}_{scenario.camera_mode}")
    return Experiment(scenario, diagram, station, detector, predictor, pbvs, controller,
                      logger, playback)


@dataclasses.dataclass
class RunResult:
    log: dict[str, np.ndarray]
    wall_s: float
    sim_s: float
    error: str | None = None


def simulate(experiment: Experiment, duration_s: float | None = None,
             record: str | Path | None = None, realtime_rate: float = 0.0) -> RunResult:
    """Simulates the experiment for ``duration_s`` (default: the scenario's).

    A failure inside the simulation (e.g. the physics solver) ends the run early; the log up
    to there is kept and the error is reported in the result, never lost."""
    duration_s = experiment.scenario.duration_s if duration_s is None else duration_s
    simulator = Simulator(experiment.diagram)
    simulator.set_target_realtime_rate(realtime_rate)
    simulator.Initialize()
    error = None
    start = time.perf_counter()
    try:
        simulator.AdvanceTo(duration_s)
    except RuntimeError as exc:
        error = f"simulation stopped at t = {simulator.get_context().get_time():.3f} s: {exc}"
        log.error(error.splitlines()[0])
    wall = time.perf_counter() - start
    if record is not None and experiment.playback is not None:
        path = experiment.playback.save(record)
        log.info("playback saved to %s", path)
    return RunResult(experiment.logger.arrays(), wall, simulator.get_context().get_time(), error)


def configure(scenario: Scenario, strategy: str | None = None, seed: int | None = None,
              camera: str | None = None, duration_s: float | None = None) -> Scenario:
    """A copy of ``scenario`` with the command line's overrides (None: keep)."""
    scenario = dataclasses.replace(scenario)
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
    return scenario


def run(scenario: Scenario, meshcat: Meshcat | None = None,
        record: str | Path | None = None) -> tuple[RunResult, dict]:
    """Builds, simulates and scores one run; returns the result and its summary (the
    :func:`dt2c_drake.metrics.run_summary` figures plus wall and simulated time)."""
    experiment = build_experiment(scenario, meshcat=meshcat, visualize=record is not None)
    result = simulate(experiment, record=record)
    summary = run_summary(result.log)
    summary.update(scenario=scenario.name, strategy=scenario.strategy.name, seed=scenario.seed,
                   camera=scenario.camera_mode, wall_s=result.wall_s, sim_s=result.sim_s,
                   error=result.error)
    if result.error:
        summary["success"] = False
        summary["failure_reasons"].append(result.error.splitlines()[0])
    return result, summary
