"""The fault-injection campaign (``dt2c stress``): randomized runs under faults, each checked
against invariants from ground truth.

Run i of a campaign of seed S draws, from a generator seeded with (S, i) (:func:`draw_case`):
a strategy (servo x controller, uniformly), a loss policy (``stop`` or ``recover``), a target
path of the loss study's family (``study.study_target``: 3 m straight, an arc of 10-180 deg
and radius 0.5-4 m to either side, 3 m straight, peak speed 0.5-2.0 m/s), a start offset of
the robot's base (+-0.5 m along x and y, +-15 deg of yaw), and a set of faults: each kind of
:class:`~dt2c_drake.sim.faults.FaultsConfig` is on with probability one half, its magnitude
drawn from the ranges of :data:`FAULT_RANGES`. The run is the shipped dynamic scenario with
these, robot-target contact simulated, the projected camera by default.

The invariants (:func:`check_invariants`), on the controller's output and the plant's state
at every control period (:class:`~dt2c_drake.analysis.run_log.ControlLog`) and the run log:

- ``crash``: the run raised or the simulation stopped;
- ``nonfinite``: a non-finite robot position, velocity or command;
- ``velocity_bound_violations``: a command outside kappa (Table III) by more than 1e-9;
- ``joint_limit_violations``: an arm joint outside its position limits by more than 1e-6 rad;
- ``unanswered_qp_failures``: a period whose solve failed (ProxQP status other than solved,
  the solver not run because the target is lost aside) with a non-zero command, or not
  counted in the controller's ``failures``;
- ``contacts``: a logged sample with a point contact between the robot and the target.
"""

import dataclasses
import math
import traceback
from typing import Any

import numpy as np

from dt2c_drake.analysis.study import StudyCase, study_scenario, study_target
from dt2c_drake.control.controller import STATUS_STOPPED
from dt2c_drake.control.pbvs import SERVOS
from dt2c_drake.control.policies import CONTROLLERS
from dt2c_drake.control.qp import SOLVED
from dt2c_drake.experiment import run
from dt2c_drake.markers import marker_layout
from dt2c_drake.models import N_BASE, N, joint_position_limits, make_robot_kinematics_plant
from dt2c_drake.params import paper_params
from dt2c_drake.sim.faults import FaultsConfig, MarkerOcclusion
from dt2c_drake.sim.scenario import Scenario, load_scenario
from dt2c_drake.sim.trajectory import SIDES

SCENARIO = "dynamic_target"
STRESS_LOSS_POLICIES = ("stop", "recover")
TURN_DEG, RADIUS_M, PEAK_SPEED_MPS = (10.0, 180.0), (0.5, 4.0), (0.5, 2.0)
START_OFFSET = (0.5, 0.5, math.radians(15.0))  # +- x, y (m), yaw (rad)
# Each fault's range (uniform); intervals start anywhere in the run's first duration_s.
FAULT_RANGES: dict[str, tuple[float, float]] = {
    "drop_probability": (0.0, 0.3), "burst_probability": (0.0, 0.05), "burst_frames": (2, 30),
    "occlusion_s": (0.2, 3.0), "marker_occlusion_s": (0.5, 5.0), "extra_latency_s": (0.0, 0.2),
    "corner_noise_px": (0.0, 2.0), "outlier_probability": (0.0, 0.1),
    "nonfinite_probability": (0.0, 0.1), "stall_s": (0.05, 1.0),
}
VIOLATIONS = ("crash", "nonfinite", "velocity_bound_violations", "joint_limit_violations",
              "unanswered_qp_failures", "contacts")
# campaign_counts' name of each violation's count of runs
VIOLATION_COUNTS = tuple("crashes" if v == "crash" else v for v in VIOLATIONS)
_COMMAND_TOLERANCE, _JOINT_TOLERANCE_RAD = 1e-9, 1e-6


@dataclasses.dataclass(frozen=True)
class StressCase:
    """One run of a campaign: what :func:`draw_case` drew."""

    campaign_seed: int
    index: int
    servo: str
    controller: str
    loss_policy: str
    turn_deg: float
    radius_m: float
    side: str
    peak_speed: float
    start_offset: tuple[float, float, float]
    faults: FaultsConfig

    @property
    def strategy(self) -> str:
        return f"{self.servo}+{self.controller}"

    @property
    def seed(self) -> int:
        """The run's own seed (camera noise, faults): distinct per run and campaign."""
        return self.campaign_seed * 100003 + self.index + 1

    def key(self, camera: str, after_stop_s: float) -> str:
        return f"S{self.campaign_seed}_run{self.index:04d}_{camera}_after{after_stop_s:g}"

    def to_json(self) -> dict[str, Any]:
        record = dataclasses.asdict(self)
        record.update(seed=self.seed, start_offset=list(self.start_offset))
        return record


def _intervals(rng: np.random.Generator, duration_s: float, length_s: tuple[float, float]
               ) -> list[list[float]]:
    return [[float(rng.uniform(0.0, duration_s)), float(rng.uniform(*length_s))]
            for _ in range(int(rng.integers(1, 3)))]


def draw_faults(rng: np.random.Generator, duration_s: float) -> FaultsConfig:
    """A random set of faults (each kind on with probability 1/2; :data:`FAULT_RANGES`)."""
    r, ids = FAULT_RANGES, marker_layout().ids
    on = rng.random(9) < 0.5  # drawn in full whatever comes after: the kinds stay apart
    faults = FaultsConfig()
    if on[0]:
        faults.drop_probability = float(rng.uniform(*r["drop_probability"]))
    if on[1]:
        faults.burst_probability = float(rng.uniform(*r["burst_probability"]))
        faults.burst_frames = int(rng.integers(r["burst_frames"][0], r["burst_frames"][1] + 1))
    if on[2]:
        faults.occlusions = _intervals(rng, duration_s, r["occlusion_s"])
    if on[3]:
        faults.marker_occlusions = [
            MarkerOcclusion(start, length, sorted(int(m) for m in rng.choice(
                ids, size=int(rng.integers(1, 4)), replace=False)))
            for start, length in _intervals(rng, duration_s, r["marker_occlusion_s"])]
    if on[4]:
        faults.extra_latency_s = float(rng.uniform(*r["extra_latency_s"]))
    if on[5]:
        faults.corner_noise_px = float(rng.uniform(*r["corner_noise_px"]))
    if on[6]:
        faults.outlier_probability = float(rng.uniform(*r["outlier_probability"]))
    if on[7]:
        faults.nonfinite_probability = float(rng.uniform(*r["nonfinite_probability"]))
    if on[8]:
        faults.controller_stalls = _intervals(rng, duration_s, r["stall_s"])
    return faults


def draw_case(campaign_seed: int, index: int, base: Scenario) -> StressCase:
    """Run ``index`` of the campaign ``campaign_seed`` on ``base`` (module docstring); its
    faults' intervals start while the target moves (its hold included)."""
    rng = np.random.default_rng([campaign_seed, index])
    servo = SERVOS[int(rng.integers(len(SERVOS)))]
    controller = CONTROLLERS[int(rng.integers(len(CONTROLLERS)))]
    policy = STRESS_LOSS_POLICIES[int(rng.integers(len(STRESS_LOSS_POLICIES)))]
    turn, radius = float(rng.uniform(*TURN_DEG)), float(rng.uniform(*RADIUS_M))
    side = SIDES[int(rng.integers(len(SIDES)))]
    speed = float(rng.uniform(*PEAK_SPEED_MPS))
    offset = tuple(float(v) for v in rng.uniform(-1.0, 1.0, 3) * np.asarray(START_OFFSET))
    target = study_target(base, StudyCase(controller, servo, turn, radius, side, speed, 0))
    return StressCase(campaign_seed, index, servo, controller, policy, turn, radius, side,
                      speed, offset, draw_faults(rng, target.hold_s + target.duration_s))


def stress_scenario(base: Scenario, case: StressCase, camera: str, after_s: float) -> Scenario:
    """``base`` on the case's path (the loss study's), with its strategy, loss policy, start
    offset and faults, robot-target contact simulated."""
    study_case = StudyCase(case.controller, case.servo, case.turn_deg, case.radius_m, case.side,
                           case.peak_speed, case.seed)
    robot = dataclasses.replace(base.robot, base_pose=(np.asarray(base.robot.base_pose)
                                                       + case.start_offset).tolist())
    scenario = dataclasses.replace(base, robot=robot, loss_policy=case.loss_policy,
                                   faults=case.faults, robot_target_contact=True)
    scenario = study_scenario(scenario, study_case, camera, after_s)
    scenario.validate(f"stress run {case.index}")
    return scenario


def check_invariants(control: dict[str, np.ndarray], log: dict[str, np.ndarray]
                     ) -> dict[str, int]:
    """The number of violating samples of each invariant but ``crash`` (module docstring)."""
    P = paper_params().whole_body_qp
    lower, upper = np.asarray(P.kappa_minus[:N]), np.asarray(P.kappa_plus[:N])
    q_lower, q_upper = joint_position_limits(*make_robot_kinematics_plant())
    command, q, v = control["velocity_command"], control["q"], control["v"]
    finite = np.all(np.isfinite(command), axis=1) & np.all(np.isfinite(q), axis=1) & np.all(
        np.isfinite(v), axis=1)
    with np.errstate(invalid="ignore"):
        out_of_bounds = np.any((command < lower - _COMMAND_TOLERANCE)
                               | (command > upper + _COMMAND_TOLERANCE), axis=1)
        arm = slice(N_BASE, N)
        out_of_limits = np.any((q[:, arm] < q_lower[arm] - _JOINT_TOLERANCE_RAD)
                               | (q[:, arm] > q_upper[arm] + _JOINT_TOLERANCE_RAD), axis=1)
    status = control["qp_status"]
    failed = (status != SOLVED.value) & (status != STATUS_STOPPED)
    failures = control["qp_failures"]
    # a failed period's command is zero, and the count has grown at least once per failure
    unanswered = failed & np.any(command != 0.0, axis=1)
    if failed.any() and failures[-1] < np.count_nonzero(failed):
        unanswered |= failed
    contacts = log.get("robot_target_contacts", np.zeros(0))
    return {"nonfinite": int(np.count_nonzero(~finite)),
            "velocity_bound_violations": int(np.count_nonzero(out_of_bounds)),
            "joint_limit_violations": int(np.count_nonzero(out_of_limits)),
            "unanswered_qp_failures": int(np.count_nonzero(unanswered)),
            "contacts": int(np.count_nonzero(contacts > 0))}


def stress_one(case: StressCase, camera: str, after_s: float) -> dict[str, Any]:
    """One run in a worker process: its record (``key``, the case, ``outcome``, the
    violations' counts, the summary's figures). An exception is recorded, not raised."""
    record = _record_head(case, camera, after_s)
    violations = dict.fromkeys(VIOLATIONS, 0)
    try:
        scenario = stress_scenario(load_scenario(SCENARIO), case, camera, after_s)
        result, summary = run(scenario, control_log=True)
        violations.update(check_invariants(result.control, result.log))
        violations["crash"] = int(result.error is not None)
        outcome = "crash" if result.error else ("success" if summary["success"] else "failure")
        record.update(error=result.error, success=summary["success"],
                      failure_reasons=summary["failure_reasons"], sim_s=summary["sim_s"],
                      wall_s=summary["wall_s"], qp_failures=summary["qp_failures"],
                      lost_max_s=summary["lost_max_s"])
    except Exception as exc:  # a crash is what the campaign looks for: recorded, never lost
        return crash_record(case, camera, after_s, f"{type(exc).__name__}: {exc}",
                            traceback.format_exc())
    record.update(outcome=outcome, violations=violations)
    return record


def crash_record(case: StressCase, camera: str, after_s: float, error: str,
                 trace: str | None = None) -> dict[str, Any]:
    """The record of a run that crashed (raised, or its worker process died): outcome
    ``crash``, the ``crash`` violation and the error."""
    return {**_record_head(case, camera, after_s), "error": error, "traceback": trace,
            "success": False, "outcome": "crash",
            "violations": {**dict.fromkeys(VIOLATIONS, 0), "crash": 1}}


def _record_head(case: StressCase, camera: str, after_s: float) -> dict[str, Any]:
    """What every record of a run starts with: its key, camera and case."""
    return {"key": case.key(camera, after_s), "camera": camera, "after_stop_s": after_s,
            **case.to_json(), "strategy": case.strategy}


def campaign_counts(records: list[dict[str, Any]]) -> dict[str, int]:
    """``runs``, the runs with each violation (``crashes`` for ``crash``) and ``successes``."""
    counts = {"runs": len(records)}
    for name, count in zip(VIOLATIONS, VIOLATION_COUNTS, strict=True):
        counts[count] = sum(r["violations"][name] > 0 for r in records)
    counts["successes"] = sum(bool(r.get("success")) for r in records)
    return counts
