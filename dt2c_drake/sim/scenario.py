"""Scenario files (``diagrams/*.yaml``): what one experiment run is.

Loaded with :func:`load_scenario` into the dataclasses below (pydrake's ``yaml_load_typed``
through :func:`dt2c_drake.config.load_typed`): an unknown key, a wrong type, an unknown
choice or a missing file raises one :class:`~dt2c_drake.config.ConfigError` naming the file
and the key. Schema (every key optional; defaults in brackets):

- ``name`` [""]: label for outputs.
- ``seed`` [0]: seeds image noise and the initial-pose perturbation of a run.
- ``duration_s`` [30]: simulated time of the run.
- ``plant_time_step_s`` [null: the control period, 2 ms at the paper's rate]: discrete
  MultibodyPlant (SAP) step, one plant step per command by default (at 1 ms the step
  responses are 2-3 ms quicker and the projected Table IVs the same within 0.001 m,
  `dt2c bench plant --time-step`); read it as :attr:`Scenario.plant_step_s`.
- ``robot_target_contact`` [false]: simulate contact between the robot and the target (the
  robot's self-contact never is: the controller, like the paper's, does not avoid it).
- ``control_rate_hz`` [paper's ``qp_rate_hz``]: rate of the PBVS and the QP (the predictor
  runs at the camera's frame events).
- ``strategy``: ``servo`` (``avs`` | ``apvs`` | ``ipvs``, ours: the IMM of the target's
  planar motion in the odometry's frame) and ``controller`` (``hmc`` | ``dt2c`` | ``vdt2c``).
- ``loss_policy`` [stop]: once the servo has lost the target, ``stop`` (the paper's: the
  command is zero and the robot stops), ``hold_fov`` (ours: the QP runs on with a zero
  reference, DT²C's FoV term turning the camera toward the last pose seen) or ``recover``
  (ours: the servo coasts on its prediction, then searches, then stops;
  :mod:`dt2c_drake.control.recovery`; the success criterion becomes "re-acquired and
  converged").
- ``whole_body``: ``reference_scaling`` [exact] (``exact``: an unreachable reference is
  scaled, its direction kept, only as far as the bounds need; ``slack_box``: until the slack
  alone could realise it), ``hmc_form`` [paper] (``paper`` | ``public_code``: HMC as its
  public example code forms it) and ``collision_avoidance`` [false] (ours: NEO's collision
  dampers in the QP of every controller, :mod:`dt2c_drake.control.collision`) and
  ``move_base`` [true] (false, ours: the QP holds the base's rates at zero, an arm-only
  controller for a base parked). See :mod:`dt2c_drake.control.wholebody`.
- ``robot``: ``base_pose`` [x, y, yaw] in {W}; ``arm_q`` (six UR5e joint angles, rad);
  ``initial_perturbation`` [dx, dy, dyaw] standard deviations applied per seed;
  ``base_acceleration_limits`` [true]: the base controller limits the command's
  accelerations (the RB-KAIROS+'s published limits, ``paper_parameters.yaml``, ``robot``);
  ``command_watchdog`` [true]: a command older than the watchdog's timeout is stale and the
  robot brakes to rest (``paper_parameters.yaml``, ``robot.command_watchdog``); false: a
  stale command is followed on; ``odometry`` [``paper_parameters.yaml``, ``robot.odometry``]:
  the errors of the base's odometry, which IPVS uses (``scale_error`` [x, y],
  ``yaw_rate_bias``, ``translation_noise_density``, ``yaw_noise_density``; all 0: exact),
  its noise seeded by ``seed``.
- ``target``: ``initial_pose`` [x, y, yaw] of the vehicle; ``waypoints`` [[x, y], ...]
  (empty: static target); ``hold_s``; ``duration_s`` of the cubic timing law; ``reverse``
  [false]: driven backwards; ``then`` [[]]: legs that follow, each with ``waypoints``,
  ``hold_s`` (from the end of the leg before), ``duration_s`` and ``reverse``; ``board``
  [null: on its mast, {T} 0.95 m high]: where the marker board stands, {T}'s [x, z] in the
  vehicle's frame {V} (clear of the ground and of the chassis' box; the estimators and the
  collision dampers know it, as they know the vehicle's box).
- ``camera_mode`` [rendered]: ``rendered`` (rendered colour images, ArUco detection)
  or ``projected`` (the marker corners projected from ground truth through the same
  intrinsics; fast, for many-run experiments).
- ``camera``: :class:`~dt2c_drake.perception.camera_model.CameraConfig` (width, height,
  fov_x_deg, rate_hz, near_m, far_m, noise_sigma, renderer: ``vtk`` | ``gl``); ``detector``:
  :class:`~dt2c_drake.perception.config.DetectorConfig`; ``projected``:
  :class:`~dt2c_drake.perception.config.ProjectedCameraConfig` (pixel noise, dropped frames,
  ...). Each key left out keeps its value from ``dt2c_drake/data/vision.yaml``. The
  projected camera's noise is seeded by ``seed``.
- ``faults``: :class:`~dt2c_drake.sim.faults.FaultsConfig` (dropped frames and bursts,
  occlusions of the board or of markers, extra latency, corner noise, outlier poses,
  non-finite corners, controller stalls; schema in :mod:`dt2c_drake.sim.faults`), seeded by
  ``seed``; none by default.
"""

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dt2c_drake.config import ConfigError, load_typed
from dt2c_drake.control.controller import LOSS_POLICIES
from dt2c_drake.control.pbvs import SERVOS
from dt2c_drake.control.policies import CONTROLLERS, HMC_FORMS
from dt2c_drake.control.wholebody import REFERENCE_SCALINGS
from dt2c_drake.markers import marker_layout
from dt2c_drake.models import N_ARM, board_mount_error
from dt2c_drake.params import OdometryParams, paper_params
from dt2c_drake.perception.camera_model import CameraConfig
from dt2c_drake.perception.config import (
    DetectorConfig,
    ProjectedCameraConfig,
    VisionConfig,
    vision_config,
)
from dt2c_drake.sim.camera import CAMERA_MODES
from dt2c_drake.sim.faults import FaultsConfig, FrameFaults
from dt2c_drake.sim.trajectory import TargetTrajectory

DIAGRAMS_DIR = Path(__file__).resolve().parents[2] / "diagrams"



def camera_label(camera_mode: str, renderer: str | None) -> str:
    """``projected`` or ``rendered (<renderer>)``, for titles and reports."""
    return f"{camera_mode} ({renderer})" if renderer else camera_mode


@dataclasses.dataclass
class StrategyConfig:
    servo: str = dataclasses.field(default="apvs", metadata={"choices": SERVOS})
    controller: str = dataclasses.field(default="dt2c", metadata={"choices": CONTROLLERS})

    @property
    def name(self) -> str:
        """The paper's label, e.g. ``apvs+dt2c``."""
        return f"{self.servo}+{self.controller}"


def parse_strategy(text: str) -> StrategyConfig:
    """``apvs+dt2c`` -> StrategyConfig; a clear ValueError for anything else."""
    servo, _, controller = text.strip().lower().partition("+")
    if servo not in SERVOS or controller not in CONTROLLERS:
        valid = ", ".join(f"{s}+{c}" for s in SERVOS for c in CONTROLLERS)
        raise ValueError(f"unknown strategy {text!r} (valid: {valid})")
    return StrategyConfig(servo=servo, controller=controller)


@dataclasses.dataclass
class WholeBodyConfig:
    """Modelling choices of the whole-body controllers (:mod:`dt2c_drake.control.wholebody`)."""

    reference_scaling: str = dataclasses.field(default="exact",
                                               metadata={"choices": REFERENCE_SCALINGS})
    hmc_form: str = dataclasses.field(default="paper", metadata={"choices": HMC_FORMS})
    collision_avoidance: bool = False
    move_base: bool = True


@dataclasses.dataclass
class RobotConfig:
    base_pose: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    arm_q: list[float] = dataclasses.field(default_factory=lambda: [0.0] * N_ARM)
    initial_perturbation: list[float] = dataclasses.field(default_factory=lambda: [0.0] * 3)
    base_acceleration_limits: bool = True
    command_watchdog: bool = True
    odometry: OdometryParams = dataclasses.field(
        default_factory=lambda: dataclasses.replace(paper_params().robot.odometry))


@dataclasses.dataclass
class TargetLeg:
    """A leg that follows the one before: its hold from that leg's end, its path from where
    that leg ends, driven backwards if ``reverse``."""

    waypoints: list[list[float]] = dataclasses.field(default_factory=list)
    hold_s: float = 0.0
    duration_s: float = 1.0
    reverse: bool = False


@dataclasses.dataclass
class TargetConfig:
    initial_pose: list[float] = dataclasses.field(default_factory=lambda: [3.0, 0.0, 0.0])
    waypoints: list[list[float]] = dataclasses.field(default_factory=list)
    hold_s: float = 0.0
    duration_s: float = 1.0
    reverse: bool = False
    then: list[TargetLeg] = dataclasses.field(default_factory=list)
    board: list[float] | None = None  # {T} at [x, z] in {V}; None: the model's

    def trajectory(self) -> TargetTrajectory:
        return TargetTrajectory(self.initial_pose, self.waypoints, self.hold_s, self.duration_s,
                                self.reverse, [(leg.waypoints, leg.hold_s, leg.duration_s,
                                                leg.reverse) for leg in self.then])


@dataclasses.dataclass
class Scenario:
    name: str = ""
    seed: int = 0
    duration_s: float = 30.0
    plant_time_step_s: float | None = None  # None: the control period (plant_step_s)
    robot_target_contact: bool = False
    control_rate_hz: float = dataclasses.field(
        default_factory=lambda: paper_params().experiments.qp_rate_hz)
    strategy: StrategyConfig = dataclasses.field(default_factory=StrategyConfig)
    loss_policy: str = dataclasses.field(default="stop", metadata={"choices": LOSS_POLICIES})
    whole_body: WholeBodyConfig = dataclasses.field(default_factory=WholeBodyConfig)
    robot: RobotConfig = dataclasses.field(default_factory=RobotConfig)
    target: TargetConfig = dataclasses.field(default_factory=TargetConfig)
    camera_mode: str = dataclasses.field(default="rendered", metadata={"choices": CAMERA_MODES})
    camera: CameraConfig = dataclasses.field(default_factory=lambda: vision_config().camera)
    detector: DetectorConfig = dataclasses.field(
        default_factory=lambda: vision_config().detector)
    projected: ProjectedCameraConfig = dataclasses.field(
        default_factory=lambda: vision_config().projected)
    faults: FaultsConfig = dataclasses.field(default_factory=FaultsConfig)

    @property
    def control_period_s(self) -> float:
        return 1.0 / self.control_rate_hz

    @property
    def plant_step_s(self) -> float:
        """The plant's time step: ``plant_time_step_s``, or the control period if unset."""
        return self.control_period_s if self.plant_time_step_s is None else self.plant_time_step_s

    @property
    def renderer(self) -> str | None:
        """The rendered camera's renderer; None with the projected camera (nothing renders)."""
        return self.camera.renderer if self.camera_mode == "rendered" else None

    @property
    def camera_label(self) -> str:
        return camera_label(self.camera_mode, self.renderer)

    def X_TCstar(self) -> np.ndarray:
        """The goal {C*} in {T} (4 x 4): the paper's Table I (``frames``), for every stage
        that needs it."""
        return paper_params().frames.X_TCstar()

    def vision(self) -> VisionConfig:
        """The vision configuration of this run; the projected noise seeded by ``seed``."""
        projected = dataclasses.replace(self.projected, seed=self.seed)
        return VisionConfig(camera=self.camera, detector=self.detector, projected=projected)

    def frame_faults(self) -> FrameFaults | None:
        """The run's sensing faults, seeded by ``seed`` (None: no sensing fault)."""
        if not self.faults.sensing:
            return None
        return FrameFaults(self.faults, self.seed, self.camera.period_s)

    def validate(self, source: str) -> None:
        """Checks what the schema cannot (lengths, signs); raises ConfigError naming the key."""
        def need(ok: bool, key: str, what: str) -> None:
            if not ok:
                raise ConfigError(f"{source}: key '{key}': {what}")

        need(len(self.robot.base_pose) == 3, "robot.base_pose", "expected [x, y, yaw]")
        need(len(self.robot.arm_q) == N_ARM, "robot.arm_q", f"expected {N_ARM} joint angles")
        need(len(self.robot.initial_perturbation) == 3, "robot.initial_perturbation",
             "expected [dx, dy, dyaw]")
        odometry = self.robot.odometry
        need(len(odometry.scale_error) == 2, "robot.odometry.scale_error",
             f"expected [x, y], got {odometry.scale_error}")
        for key in ("yaw_rate_bias", "translation_noise_density", "yaw_noise_density"):
            value = getattr(odometry, key)
            need(math.isfinite(value), f"robot.odometry.{key}", f"must be finite, got {value}")
        for key in ("translation_noise_density", "yaw_noise_density"):
            value = getattr(odometry, key)
            need(value >= 0, f"robot.odometry.{key}", f"must be >= 0, got {value}")
        need(len(self.target.initial_pose) == 3, "target.initial_pose", "expected [x, y, yaw]")
        for i, w in enumerate(self.target.waypoints):
            need(len(w) == 2, f"target.waypoints[{i}]", "expected [x, y]")
        need(self.target.hold_s >= 0, "target.hold_s", "must be >= 0")
        need(self.target.duration_s > 0, "target.duration_s", "must be > 0")
        problem = board_mount_error(self.target.board)
        need(problem is None, "target.board", problem or "")
        for i, leg in enumerate(self.target.then):
            key = f"target.then[{i}]"
            need(len(leg.waypoints) > 0, f"{key}.waypoints", "a leg needs waypoints")
            for j, w in enumerate(leg.waypoints):
                need(len(w) == 2, f"{key}.waypoints[{j}]", "expected [x, y]")
            need(leg.hold_s >= 0, f"{key}.hold_s", "must be >= 0")
            need(leg.duration_s > 0, f"{key}.duration_s", "must be > 0")
        need(self.duration_s > 0, "duration_s", f"must be > 0, got {self.duration_s}")
        need(self.seed >= 0, "seed", f"must be >= 0, got {self.seed}")
        need(self.control_rate_hz > 0, "control_rate_hz",
             f"must be > 0, got {self.control_rate_hz}")
        need(0 < self.plant_step_s <= 0.01, "plant_time_step_s",
             f"must be in (0, 0.01], got {self.plant_time_step_s}")
        self.vision().validate(source)
        self.faults.validate(source, marker_layout().ids)
        try:
            self.target.trajectory()
        except ValueError as exc:
            raise ConfigError(f"{source}: key 'target.waypoints': {exc}") from exc

    def perturbed_base_pose(self) -> np.ndarray:
        """The robot's initial base pose with this seed's perturbation (seed 0: none)."""
        pose = np.asarray(self.robot.base_pose, dtype=float)
        if self.seed == 0:
            return pose
        rng = np.random.default_rng(self.seed)
        return pose + rng.normal(0.0, 1.0, 3) * np.asarray(self.robot.initial_perturbation)


def load_scenario(filename: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Loads and validates a scenario file (see the module docstring for the schema), with
    ``overrides`` (``"dotted.key=value"``, e.g. ``detector.method=markers``) applied to it
    first (:func:`~dt2c_drake.config.load_typed`)."""
    path = Path(filename)
    if not path.exists() and not path.suffix and (DIAGRAMS_DIR / f"{path}.yaml").exists():
        path = DIAGRAMS_DIR / f"{path}.yaml"  # ``dynamic_target`` names the shipped file
    scenario = load_typed(Scenario, path, defaults=Scenario(), overrides=overrides)
    if not scenario.name:
        scenario.name = path.stem
    return scenario
