"""The run's log, the Drake way: the vector signals in a ``VectorLogSink``, sampled at
``LOG_RATE_HZ``; the poses are derived after the run from the logged positions.

Logged: the plant's robot and target states (ground truth: the paper's Vicon), the detector's
``valid``, ``measurement_time`` and ``num_markers``, the PBVS's ``B_v_E`` and the controller's
``velocity_command``, ``failures`` and ``qp_info``. :meth:`RunLog.arrays` turns the logs
into the metrics' arrays: the camera, target and base poses (the frames
:class:`~dt2c_drake.sim.plant.GroundTruth` gives, on a context of the same plant), the desired
pose {C*}, whether the target is in the image, the detection age.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.framework import BasicVector, Context, DiagramBuilder, LeafSystem, OutputPort
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, VectorLogSink

from dt2c_drake.models import BASE_FRAME, CAMERA_FRAME, TARGET_FRAME
from dt2c_drake.perception.camera_model import camera_info
from dt2c_drake.perception.projection import target_visibility
from dt2c_drake.sim.plant import Station
from dt2c_drake.sim.scenario import Scenario

# Rate at which the run is sampled (the metrics' time base).
LOG_RATE_HZ = 50.0


def _log_ports(builder: DiagramBuilder, ports: dict[str, OutputPort], name: str,
               period_s: float) -> tuple[VectorLogSink, dict[str, slice]]:
    """One ``VectorLogSink`` ``name`` of ``ports`` stacked by a ``Multiplexer``
    (``<name>_signals``), sampled every ``period_s``: the sink and each port's rows in it."""
    mux = builder.AddNamedSystem(f"{name}_signals",
                                 Multiplexer([port.size() for port in ports.values()]))
    rows, start = {}, 0
    for i, (port_name, port) in enumerate(ports.items()):
        builder.Connect(port, mux.get_input_port(i))
        rows[port_name] = slice(start, start + port.size())
        start += port.size()
    sink = LogVectorOutput(mux.get_output_port(), builder, period_s)
    sink.set_name(name)
    return sink, rows


class ContactMonitor(LeafSystem):
    """Contact between the robot and the target, from the plant's ``contact_results`` (input):
    output ``robot_target_contacts`` (1), the number of point contacts between a body of one
    and a body of the other. Computed when pulled: connect it only to a logger."""

    def __init__(self, plant: MultibodyPlant, robot: ModelInstanceIndex,
                 target: ModelInstanceIndex) -> None:
        super().__init__()
        self._robot = {int(i) for i in plant.GetBodyIndices(robot)}
        self._target = {int(i) for i in plant.GetBodyIndices(target)}
        self.contact_results = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults()))
        self.robot_target_contacts = self.DeclareVectorOutputPort(
            "robot_target_contacts", 1, self._calc)

    def _calc(self, context: Context, output: BasicVector) -> None:
        results = self.contact_results.Eval(context)
        count = 0
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            pair = {int(info.bodyA_index()), int(info.bodyB_index())}
            count += bool(pair & self._robot) and bool(pair & self._target)
        output.SetAtIndex(0, float(count))


class RunLog:
    """One ``VectorLogSink`` (``run_log``) of the run's signals (``signals``: name -> vector
    output port) and the plant's states, stacked by a ``Multiplexer`` (``run_log_signals``):
    one publish event per sample. :meth:`arrays` reads it from the simulation's context."""

    def __init__(self, builder: DiagramBuilder, scenario: Scenario, station: Station,
                 signals: dict[str, OutputPort], rate_hz: float = LOG_RATE_HZ) -> None:
        self._station = station
        self._info = camera_info(scenario.camera)
        self._X_TCstar = scenario.X_TCstar()
        sources = {"robot_state": station.robot_state,
                   "target_state": station.plant.get_state_output_port(station.target),
                   **signals}
        if scenario.robot_target_contact:
            monitor = builder.AddNamedSystem("contact_monitor", ContactMonitor(
                station.plant, station.robot, station.target))
            builder.Connect(station.plant.get_contact_results_output_port(),
                            monitor.contact_results)
            sources["robot_target_contacts"] = monitor.robot_target_contacts
        self.sink, self._rows = _log_ports(builder, sources, "run_log", 1.0 / rate_hz)

    def _poses(self, robot_q: np.ndarray, target_q: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """X_WC, X_WT, X_WB (K x 4 x 4) at the logged positions (columns of the logs)."""
        plant, robot, target = self._station.plant, self._station.robot, self._station.target
        context = plant.CreateDefaultContext()
        frames = (plant.GetFrameByName(CAMERA_FRAME, robot),
                  plant.GetFrameByName(TARGET_FRAME, target),
                  plant.GetFrameByName(BASE_FRAME, robot))
        poses = np.empty((3, robot_q.shape[1], 4, 4))
        for k, (q_robot, q_target) in enumerate(zip(robot_q.T, target_q.T, strict=True)):
            plant.SetPositions(context, robot, q_robot)
            plant.SetPositions(context, target, q_target)
            for i, frame in enumerate(frames):
                poses[i, k] = frame.CalcPoseInWorld(context).GetAsMatrix4()
        return poses[0], poses[1], poses[2]

    def arrays(self, context: Context) -> dict[str, np.ndarray]:
        """The run so far (``context``: the simulation's root context) as arrays, K samples
        along the first axis: ``t``; the robot's positions ``q`` and velocities ``v`` (K, 9,
        the plant's) and the target vehicle's ``target_q`` (K, 3: x, y, yaw); the camera pose
        ``p_WC``, ``R_WC``, the desired one
        ``p_WCstar``, ``R_WCstar``, the target's ``p_WT``, ``R_WT``, ``p_WB``, the vehicle's
        ``p_WV`` (z = 0); ``target_in_image`` and ``markers_visible`` (true poses,
        :func:`target_visibility`); ``detection_valid``, ``markers_used``,
        ``detection_age_s`` (time since the latest valid measurement was captured, inf
        before the first); ``B_v_E``, ``velocity_command``, ``qp_failures``,
        ``reference_scale`` (the factor the controller scaled B_v_E by, 1: none;
        ``WholeBodyQp.reference_factor``), ``qp_status`` (its ``qp_info``) and
        ``servo_phase`` (the PBVS's ``phase``: :class:`~dt2c_drake.control.recovery.
        LossPhase`); with ``robot_target_contact``, ``robot_target_contacts``
        (:class:`ContactMonitor`); with a predictor, ``predictor_model`` (K, its model's
        size: APVS's Kalman model, IPVS's IMM model); with odometry, ``x_OB`` (K, 3)."""
        log = self.sink.FindLog(context)
        data = {name: log.data()[rows] for name, rows in self._rows.items()}
        t = log.sample_times().copy()
        K = len(t)
        n_robot = self._station.plant.num_positions(self._station.robot)
        n_target = self._station.plant.num_positions(self._station.target)
        X_WC, X_WT, X_WB = self._poses(data["robot_state"][:n_robot],
                                       data["target_state"][:n_target])
        X_WCstar = X_WT @ self._X_TCstar
        visibility = [target_visibility(RigidTransform(X).inverse() @ RigidTransform(Y),
                                        self._info) for X, Y in zip(X_WC, X_WT, strict=True)]
        detection_valid = data["valid"][0] > 0.5
        seen = np.maximum.accumulate(detection_valid) if K else np.zeros(0, bool)
        qp_info = data["qp_info"].T
        contacts = data.get("robot_target_contacts")
        optional = {name: data[name].T.copy() for name in ("predictor_model", "x_OB")
                    if name in data}
        return {
            "t": t, "q": data["robot_state"][:n_robot].T.copy(),
            "v": data["robot_state"][n_robot:].T.copy(),
            "target_q": data["target_state"][:n_target].T.copy(),
            "p_WC": X_WC[:, :3, 3], "R_WC": X_WC[:, :3, :3],
            "p_WCstar": X_WCstar[:, :3, 3], "R_WCstar": X_WCstar[:, :3, :3],
            "p_WT": X_WT[:, :3, 3], "R_WT": X_WT[:, :3, :3], "p_WB": X_WB[:, :3, 3],
            "p_WV": np.column_stack([data["target_state"][:2].T, np.zeros(K)]),
            "target_in_image": np.array([v[0] for v in visibility], dtype=bool),
            "markers_visible": np.array([v[1] for v in visibility], dtype=int),
            "detection_valid": detection_valid, "markers_used": data["num_markers"][0].copy(),
            "detection_age_s": np.where(seen, t - data["measurement_time"][0], np.inf),
            "B_v_E": data["B_v_E"].T.copy(),
            "velocity_command": data["velocity_command"].T.copy(),
            "qp_failures": data["qp_failures"][0].copy(),
            "reference_scale": qp_info[:, 3].copy(),
            "qp_status": qp_info[:, 2].copy(),
            "servo_phase": data["servo_phase"][0].copy(),
            **({} if contacts is None else {"robot_target_contacts": contacts[0].copy()}),
            **optional,
        }


class ControlLog:
    """The controller's output and the robot's state at every control period (``control_log``
    of the experiment; :mod:`dt2c_drake.analysis.stress` checks its invariants on it): one
    ``VectorLogSink`` (``control_log``) of [velocity_command (9), qp_info (4), failures (1),
    robot_state (18)]. A sample at a period's instant holds the previous period's command
    (Drake publishes before that instant's updates), so every command is sampled once."""

    def __init__(self, builder: DiagramBuilder, station: Station, controller: LeafSystem,
                 period_s: float) -> None:
        ports = {"velocity_command": controller.GetOutputPort("velocity_command"),
                 "qp_info": controller.GetOutputPort("qp_info"),
                 "qp_failures": controller.GetOutputPort("failures"),
                 "robot_state": station.robot_state}
        self.sink, self._rows = _log_ports(builder, ports, "control_log", period_s)
        self._n = station.plant.num_positions(station.robot)

    def arrays(self, context: Context) -> dict[str, np.ndarray]:
        """``t``, ``velocity_command`` (K, 9), ``qp_status``, ``reference_scale``,
        ``qp_failures`` (K,), ``q`` and ``v`` (K, 9)."""
        log = self.sink.FindLog(context)
        data = {name: log.data()[rows].T for name, rows in self._rows.items()}
        qp_info, state = data["qp_info"], data["robot_state"]
        return {"t": log.sample_times().copy(),
                "velocity_command": data["velocity_command"].copy(),
                "qp_status": qp_info[:, 2].copy(), "reference_scale": qp_info[:, 3].copy(),
                "qp_failures": data["qp_failures"][:, 0].copy(),
                "q": state[:, :self._n].copy(), "v": state[:, self._n:].copy()}
