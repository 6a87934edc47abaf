"""The loss study (``dt2c study``): its declared family of target paths, the grids over it,
one run of it and that run's record.

A case (:class:`StudyCase`) is the shipped dynamic scenario with the target on a path of
3.0 m straight along its initial heading, a circular arc of angle phi and radius r turning
left or right, and 3.0 m straight (``trajectory.line_arc_line``), after the scenario's hold,
timed by the cubic law for a peak speed v_peak (duration D = 1.5 L / v_peak); its strategy
and seed. :func:`study_record` is the JSON record of one run: its parameters, ``success``,
the ``failure_cause`` from ground truth (``loss.classify_failure``), the peak bearing and
viewing angle up to the loss, the undetected time, the RMSEs to the run's settling time and
over the whole run, the final errors, the QP failures, the times, and for a predictive servo
its prediction errors 0.1-0.5 s ahead (:mod:`dt2c_drake.analysis.prediction`; the fields
are listed in ``dt2c study --help``).
"""

import dataclasses
import hashlib
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from dt2c_drake.analysis.loss import (
    VIEW_CAUSES,
    bearing_deg,
    board_view_angle_deg,
    camera_speed,
    classify_failure,
    undetected_time_s,
    view_hold_speed,
)
from dt2c_drake.analysis.metrics import pose_errors, rmse_until
from dt2c_drake.analysis.prediction import error_figures, prediction_errors
from dt2c_drake.control.pbvs import PREDICTIVE_SERVOS
from dt2c_drake.control.policies import CONTROLLERS
from dt2c_drake.experiment import configure, run
from dt2c_drake.sim.scenario import Scenario, TargetConfig, load_scenario
from dt2c_drake.sim.trajectory import CUBIC_PEAK_TO_MEAN, SIDES, TargetTrajectory, line_arc_line

SCENARIO = "dynamic_target"
LEAD_IN_M = 3.0  # the straight piece before the arc
EXIT_M = 3.0     # the straight piece after it

# The axes of the two grids (the declared family's values).
GRIDS: dict[str, dict[str, list]] = {
    "default": {
        "speeds": [1.0, 1.5, 2.0], "angles": [45.0, 90.0, 135.0, 180.0],
        "radii": [0.5, 1.0, 2.0, 4.0], "sides": list(SIDES), "seeds": [1],
        "controllers": list(CONTROLLERS), "servos": ["apvs"],
    },
    "full": {
        "speeds": [1.0, 1.25, 1.5, 1.75, 2.0],
        "angles": [45.0, 67.5, 90.0, 112.5, 135.0, 157.5, 180.0],
        "radii": [0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0], "sides": list(SIDES), "seeds": [1, 2, 3],
        "controllers": list(CONTROLLERS), "servos": ["apvs"],
    },
}


@dataclasses.dataclass(frozen=True)
class StudyCase:
    """One run of the study: the strategy, the path, the peak speed and the seed."""

    controller: str
    servo: str
    turn_deg: float
    radius_m: float
    side: str
    peak_speed: float
    seed: int

    @property
    def strategy(self) -> str:
        return f"{self.servo}+{self.controller}"

    def key(self, camera: str, after_stop_s: float, overrides: Sequence[str] = ()) -> str:
        """A file name naming every parameter of the run (the scenario's overrides by a
        digest of them)."""
        key = (f"{self.strategy}_phi{self.turn_deg:g}_r{self.radius_m:g}_{self.side}_"
               f"v{self.peak_speed:g}_seed{self.seed}_{camera}_after{after_stop_s:g}")
        if overrides:
            key += "_set" + hashlib.sha1("\n".join(overrides).encode()).hexdigest()[:10]
        return key


def after_stop_s(scenario: Scenario) -> float:
    """The time a scenario's run leaves after its target stops."""
    return scenario.duration_s - scenario.target.trajectory().end_time()


def study_target(scenario: Scenario, case: StudyCase) -> TargetConfig:
    """The scenario's target on the case's path from its start pose, after its hold, timed
    by the cubic law for the case's peak speed."""
    target = scenario.target
    waypoints = line_arc_line(np.asarray(target.initial_pose), LEAD_IN_M, case.turn_deg,
                              case.radius_m, case.side, EXIT_M)
    length = TargetTrajectory(target.initial_pose, waypoints).length
    return dataclasses.replace(target, waypoints=waypoints.tolist(),
                               duration_s=CUBIC_PEAK_TO_MEAN * length / case.peak_speed)


def study_scenario(base: Scenario, case: StudyCase, camera: str, after_s: float) -> Scenario:
    """``base`` with the case's strategy, seed, camera and target path, lasting until
    ``after_s`` after the target stops (checked by :func:`experiment.configure`)."""
    target = study_target(base, case)
    return configure(dataclasses.replace(base, target=target), case.strategy, case.seed,
                     camera, target.hold_s + target.duration_s + after_s)


def study_record(case: StudyCase, scenario: Scenario, log: dict[str, np.ndarray],
                 summary: dict[str, Any]) -> dict[str, Any]:
    """The JSON record of one run (see the module docstring)."""
    failure = classify_failure(log, scenario.camera, scenario.vision().projected)
    cause, failure_time = failure.cause, failure.time_s
    if summary["error"] and cause not in VIEW_CAUSES:
        cause, failure_time = "simulation_error", summary["sim_s"]
    upto = slice(None) if failure.loss_sample is None else slice(failure.loss_sample + 1)
    t, e = log["t"], pose_errors(log)
    at_loss = {"loss_distance_m": None, "loss_hold_speed_mps": None,
               "loss_camera_speed_mps": None}
    if failure.loss_sample is not None:
        k = failure.loss_sample
        at_loss = {
            "loss_distance_m": float(np.linalg.norm(log["p_WC"][k] - log["p_WT"][k])),
            "loss_hold_speed_mps": float(view_hold_speed(t, log["p_WC"], log["p_WT"],
                                                         log["R_WT"])[k]),
            "loss_camera_speed_mps": float(camera_speed(t, log["p_WC"])[k])}
    settling = summary["settling_time_s"]
    return {
        **dataclasses.asdict(case), "strategy": case.strategy, "camera": scenario.camera_mode,
        "duration_s": scenario.duration_s, "target_duration_s": scenario.target.duration_s,
        "path_length_m": scenario.target.trajectory().length,
        "success": summary["success"], "failure_cause": cause, "failure_time_s": failure_time,
        "failure_reasons": summary["failure_reasons"],
        "peak_bearing_deg": float(np.max(bearing_deg(log["p_WC"], log["R_WC"],
                                                     log["p_WT"])[upto])),
        "peak_view_angle_deg": float(np.max(board_view_angle_deg(log["p_WC"], log["p_WT"],
                                                                 log["R_WT"])[upto])),
        **at_loss,
        "undetected_s": undetected_time_s(t, log["detection_valid"]),
        "lost_max_s": summary["lost_max_s"],
        "settling_time_position_s": settling["position_m"],
        "settling_time_yaw_s": settling["yaw_deg"],
        "rmse_to_settling_position_m": rmse_until(t, e["position_m"], settling["position_m"]),
        "rmse_to_settling_yaw_deg": rmse_until(t, e["yaw_deg"], settling["yaw_deg"]),
        "rmse_position_m": summary["rmse_position_m"], "rmse_yaw_deg": summary["rmse_yaw_deg"],
        **{k: v for k, v in summary.items() if k.startswith("final_")},
        "qp_failures": summary["qp_failures"], "sim_s": summary["sim_s"],
        "wall_s": summary["wall_s"], "error": summary["error"],
        "prediction": (error_figures(prediction_errors(log, case.servo, scenario.X_TCstar(),
                                                       board=scenario.target.board))
                       if case.servo in PREDICTIVE_SERVOS else None),
    }


def study_one(case: StudyCase, camera: str, after_s: float, overrides: Sequence[str] = ()
              ) -> dict[str, Any]:
    """One run of the study in a worker process: its record, with its ``key``."""
    scenario = study_scenario(load_scenario(SCENARIO, overrides), case, camera, after_s)
    result, summary = run(scenario)
    return {"key": case.key(camera, after_s, overrides), "after_stop_s": after_s,
            "overrides": list(overrides), **study_record(case, scenario, result.log, summary)}


def grid_cases(grid: dict[str, list]) -> list[StudyCase]:
    return [StudyCase(c, s, a, r, side, v, seed)
            for v in grid["speeds"] for c in grid["controllers"] for s in grid["servos"]
            for a in grid["angles"] for r in grid["radii"] for side in grid["sides"]
            for seed in grid["seeds"]]


def summary_counts(records: Sequence[dict]) -> list[dict[str, Any]]:
    """Per strategy and peak speed (sorted by both): ``strategy``, ``peak_speed``, ``runs``,
    ``successes`` and ``causes`` (each failure cause's count, the most frequent first)."""
    groups: dict[tuple[str, float], list[dict]] = {}
    for r in records:
        groups.setdefault((r["strategy"], r["peak_speed"]), []).append(r)
    counts = []
    for (strategy, speed), group in sorted(groups.items()):
        causes = Counter(r["failure_cause"] for r in group if not r["success"])
        counts.append({"strategy": strategy, "peak_speed": speed, "runs": len(group),
                       "successes": sum(r["success"] for r in group),
                       "causes": dict(sorted(causes.items(), key=lambda x: -x[1]))})
    return counts
