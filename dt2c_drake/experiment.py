"""One experiment run: the whole diagram of the paper's pipeline, simulated and logged.

camera (rendered or projected) -> MarkerDetector -> TargetPredictor (APVS only) ->
AdaptivePbvs -> WholeBodyController -> station (velocity-controlled robot, moving target),
plus the Meshcat visualizer and a :class:`RunLogger` of every signal the metrics need
(ground truth from the plant: the paper's Vicon).
"""

import dataclasses
import logging
import math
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

# What RunLogger records every sample (RunLogger.arrays derives the rest).
_RAW_KEYS = ("t", "X_WC", "X_WT", "p_WB", "p_WV", "detection_valid", "measurement_time",
             "markers_used", "B_v_E", "velocity_command", "qp_failures", "qp_info")


class RunLogger(LeafSystem):
    """Samples ground truth and the pipeline's signals at ``rate_hz`` into numpy rows.

    Publishing only (no state): the rows live in this object, one simulation per diagram.
    The publish event only copies the signals; what derives from them (the desired pose
    {C*}, whether the target is in the image, the detection age) is computed for all
    samples at once by :meth:`arrays`, outside the simulation loop.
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
        self.qp_info = self.DeclareVectorInputPort("qp_info", 4)
        self._info = camera_info(scenario.camera)
        self._X_TCstar = paper_params().frames.X_TCstar()
        self._rows: dict[str, list] = {key: [] for key in _RAW_KEYS}
        self.DeclarePeriodicPublishEvent(1.0 / rate_hz, 0.0, self._publish)

    def _publish(self, context: Context) -> None:
        rows = self._rows
        rows["t"].append(context.get_time())
        # Copies throughout: Eval's values are the context's cache, translation() a view.
        rows["X_WC"].append(self.X_WC.Eval(context).GetAsMatrix4())  # a new matrix
        rows["X_WT"].append(self.X_WT.Eval(context).GetAsMatrix4())
        rows["p_WB"].append(self.X_WB.Eval(context).translation().copy())
        rows["p_WV"].append(self.target_state.Eval(context)[:2].copy())
        rows["detection_valid"].append(self.valid.Eval(context)[0] > 0.5)
        rows["measurement_time"].append(self.measurement_time.Eval(context)[0])
        rows["markers_used"].append(self.num_markers.Eval(context)[0])
        rows["B_v_E"].append(self.B_v_E.Eval(context).copy())
        rows["velocity_command"].append(self.velocity_command.Eval(context).copy())
        rows["qp_failures"].append(self.qp_failures.Eval(context)[0])
        rows["qp_info"].append(self.qp_info.Eval(context).copy())

    def arrays(self) -> dict[str, np.ndarray]:
        """The run so far as arrays (K samples along the first axis): ``t``; the camera
        pose ``p_WC``, ``R_WC``, the desired one ``p_WCstar``, ``R_WCstar``, the target's
        ``p_WT``, ``R_WT``, ``p_WB``, the vehicle's ``p_WV`` (z = 0); ``target_in_image`` and
        ``markers_visible`` (true poses, :func:`target_visibility`); ``detection_valid``,
        ``markers_used``, ``detection_age_s`` (time since the latest valid measurement
        was captured, inf before the first); ``B_v_E``, ``velocity_command``,
        ``qp_failures``, ``reference_scale`` (the factor the controller scaled B_v_E by, 1:
        none; ``WholeBodyQp.reference_factor``) and ``qp_status`` (its ``qp_info``)."""
        raw = {key: np.asarray(values) for key, values in self._rows.items()}
        K = len(raw["t"])
        X_WC = raw.pop("X_WC").reshape(K, 4, 4)
        X_WT = raw.pop("X_WT").reshape(K, 4, 4)
        X_WCstar = X_WT @ self._X_TCstar
        visibility = [target_visibility(RigidTransform(X).inverse() @ RigidTransform(Y),
                                        self._info) for X, Y in zip(X_WC, X_WT, strict=True)]
        seen = np.maximum.accumulate(raw["detection_valid"]) if K else np.zeros(0, bool)
        t_meas = raw.pop("measurement_time")
        return {
            "t": raw["t"], "p_WC": X_WC[:, :3, 3], "R_WC": X_WC[:, :3, :3],
            "p_WCstar": X_WCstar[:, :3, 3], "R_WCstar": X_WCstar[:, :3, :3],
            "p_WT": X_WT[:, :3, 3], "R_WT": X_WT[:, :3, :3], "p_WB": raw["p_WB"].reshape(K, 3),
            "p_WV": np.column_stack([raw["p_WV"].reshape(K, 2), np.zeros(K)]),
            "target_in_image": np.array([v[0] for v in visibility], dtype=bool),
            "markers_visible": np.array([v[1] for v in visibility], dtype=int),
            "detection_valid": raw["detection_valid"], "markers_used": raw["markers_used"],
            "detection_age_s": np.where(seen, raw["t"] - t_meas, np.inf),
            "B_v_E": raw["B_v_E"].reshape(K, 6),
            "velocity_command": raw["velocity_command"].reshape(K, 9),
            "qp_failures": raw["qp_failures"],
            "reference_scale": raw["qp_info"].reshape(K, 4)[:, 3],
            "qp_status": raw["qp_info"].reshape(K, 4)[:, 2],
        }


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
        predictor = builder.AddNamedSystem("target_predictor", TargetPredictor(
            scenario.camera.period_s, frame_offset_s=detector.release_offset_s))
        for name in ("X_CT", "valid", "measurement_time"):
            builder.Connect(detector.GetOutputPort(name), predictor.GetInputPort(name))
        builder.Connect(predictor.GetOutputPort("xi"), pbvs.GetInputPort("xi"))
    controller = builder.AddNamedSystem("whole_body_controller", WholeBodyController(
        strategy.controller, rate, loss_policy=scenario.loss_policy,
        reference_scaling=scenario.whole_body.reference_scaling,
        hmc_form=scenario.whole_body.hmc_form))
    for name in ("X_CT", "valid", "measurement_time"):
        builder.Connect(detector.GetOutputPort(name), pbvs.GetInputPort(name))
    for name in ("X_CT", "valid"):
        builder.Connect(detector.GetOutputPort(name), controller.GetInputPort(name))
    builder.Connect(station.robot_state, pbvs.GetInputPort("robot_state"))
    builder.Connect(station.robot_state, controller.GetInputPort("robot_state"))
    builder.Connect(pbvs.GetOutputPort("B_v_E"), controller.GetInputPort("B_v_E"))
    builder.Connect(pbvs.GetOutputPort("tracking"), controller.GetInputPort("tracking"))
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
    builder.Connect(controller.GetOutputPort("qp_info"), logger.qp_info)

    playback = None
    if visualize or meshcat is not None:
        playback = Playback(builder, station.scene_graph, meshcat)
    diagram = builder.Build()
    diagram.set_name(f"dt2c_{scenario.name}_{strategy.name}_{scenario.camera_mode}")
    return Experiment(scenario, diagram, station, detector, predictor, pbvs, controller,
                      logger, playback)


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

    @property
    def cores_used(self) -> float:
        """CPU time per wall-clock second: about 1 for a single-threaded run (the projected
        camera) that had a core to itself, also when the host's other tenants slowed that
        core; less when it waited for a core; more with the renderer's threads."""
        return self.cpu_s / self.wall_s


def simulate(experiment: Experiment, duration_s: float | None = None,
             record: str | Path | None = None, realtime_rate: float = 0.0) -> RunResult:
    """Simulates the experiment for ``duration_s`` (default: the scenario's).

    A failure inside the simulation (e.g. the physics solver) ends the run early; the log up
    to there is kept and the error is reported in the result, never lost. A playback that
    cannot be written (``record``) is logged and left out of the result (``playback`` None);
    the run is kept."""
    duration_s = experiment.scenario.duration_s if duration_s is None else duration_s
    simulator = Simulator(experiment.diagram)
    simulator.set_target_realtime_rate(realtime_rate)
    simulator.Initialize()
    error = None
    start, start_cpu = time.perf_counter(), time.process_time()
    try:
        simulator.AdvanceTo(duration_s)
    except RuntimeError as exc:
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
    return RunResult(experiment.logger.arrays(), wall, context.get_time(), error, cpu, playback,
                     context)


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


def run(scenario: Scenario, meshcat: Meshcat | None = None,
        record: str | Path | None = None) -> tuple[RunResult, dict]:
    """Builds, simulates and scores one run; returns the result and its summary (the
    :func:`dt2c_drake.metrics.run_summary` figures plus wall-clock, CPU and simulated
    time)."""
    experiment = build_experiment(scenario, meshcat=meshcat, visualize=record is not None)
    result = simulate(experiment, record=record)
    summary = run_summary(result.log)
    summary.update(scenario=scenario.name, strategy=scenario.strategy.name, seed=scenario.seed,
                   camera=scenario.camera_mode, renderer=scenario.renderer,
                   wall_s=result.wall_s, cpu_s=result.cpu_s, sim_s=result.sim_s,
                   error=result.error)
    if result.error:
        summary["success"] = False
        summary["failure_reasons"].append(result.error.splitlines()[0])
    return result, summary
