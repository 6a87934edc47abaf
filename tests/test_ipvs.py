"""IPVS in the diagram: the world-frame predictor's capture poses, and the closed loop, whose
estimate, put back in {W} through the odometry, is checked against the plant's truth."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from dt2c_drake.analysis.prediction import error_figures, prediction_errors
from dt2c_drake.cli import main
from dt2c_drake.control.collision import distance_log
from dt2c_drake.control.kinematics import RobotKinematics
from dt2c_drake.estimation.world_predictor import WorldTargetPredictor
from dt2c_drake.experiment import configure, run
from dt2c_drake.models import ARM_HOME, vehicle_in_board
from dt2c_drake.sim.odometry import odometry_correction, to_world
from dt2c_drake.sim.scenario import load_scenario

PERIOD, OFFSET = 1.0 / 30.0, 0.01


def _predictor_with_inputs(t_meas: float, x_OB, q_base, board=None):
    """The predictor alone, its inputs fixed: a board 2 m ahead of the camera (on the vehicle
    where ``board`` puts it), the robot at ``q_base`` with the arm at home, the odometry at
    ``x_OB``."""
    predictor = WorldTargetPredictor(PERIOD, OFFSET, max_latency_s=0.0, board=board)
    simulator = Simulator(predictor)
    context = simulator.get_mutable_context()
    kinematics = RobotKinematics().compute(np.r_[q_base, ARM_HOME, np.zeros(9)])
    X_CT = RigidTransform([0.1, 0.0, 2.0])
    predictor.kinematics.FixValue(context, AbstractValue.Make(kinematics))
    predictor.x_OB.FixValue(context, x_OB)
    predictor.GetInputPort("X_CT").FixValue(context, X_CT)
    predictor.GetInputPort("valid").FixValue(context, [1.0])
    predictor.GetInputPort("measurement_time").FixValue(context, [t_meas])
    return predictor, simulator, context, kinematics, X_CT


@pytest.mark.parametrize("board", [None, (-0.53, 0.4)])
def test_a_measurement_is_put_in_the_odometry_frame_through_its_capture_pose(board) -> None:
    x_OB, q_base = [1.2, -0.4, 0.35], [1.0, -0.5, 0.3]
    predictor, simulator, context, kinematics, X_CT = _predictor_with_inputs(
        0.0, x_OB, q_base, board)
    simulator.AdvanceTo(OFFSET + 1e-4)  # the frame captured at 0, released at the offset
    model = predictor.vehicle.Eval(context)
    X_OV = (odometry_correction(x_OB, q_base) @ kinematics.X_WC @ X_CT.GetAsMatrix4()
            @ vehicle_in_board(board))
    np.testing.assert_allclose(model[:3], [X_OV[0, 3], X_OV[1, 3],
                                           math.atan2(X_OV[1, 0], X_OV[0, 0])], atol=1e-9)
    assert model[5] == pytest.approx(X_OV[2, 3]) and model[6] == 0.0  # height, t_last
    assert predictor.num_no_pose(context) == 0


def test_a_frame_older_than_the_ring_is_rejected_and_counted() -> None:
    predictor, simulator, context, *_ = _predictor_with_inputs(-1.0, [0.0] * 3, [0.0] * 3)
    simulator.AdvanceTo(3 * PERIOD)
    assert predictor.num_no_pose(context) == 1  # once: the same measurement is not re-read
    assert math.isnan(predictor.vehicle.Eval(context)[6])  # nothing fused


@pytest.fixture(scope="module")
def ipvs_run():
    """APVS's paper scenario with IPVS and HMC, to 3 s into the target's motion."""
    scenario = configure(load_scenario("dynamic_target"), "ipvs+hmc", seed=1,
                         camera="projected", duration_s=9.0)
    result, summary = run(scenario)
    return scenario, result.log, summary


def test_the_odometry_drifts_from_the_plant_as_configured(ipvs_run) -> None:
    scenario, log, _ = ipvs_run
    drift_yaw = log["x_OB"][:, 2] - log["q"][:, 2]
    expected = scenario.robot.odometry.yaw_rate_bias * log["t"]
    assert np.abs(drift_yaw - expected).max() < 0.02  # the bias, and a small random walk
    assert 0.0 < np.abs(log["x_OB"][-1, :2] - log["q"][-1, :2]).max() < 0.2


def test_the_estimate_through_the_odometry_matches_the_plants_vehicle(ipvs_run) -> None:
    """The IMM's vehicle in {O}, put in {W} with the odometry and the true base at the same
    sample, against the plant's target: within the vision's errors."""
    _, log, summary = ipvs_run
    assert summary["lost_max_s"] < 0.5
    errors, heading = [], []
    for k in np.flatnonzero(log["t"] > 1.0):
        model = log["predictor_model"][k]
        q = log["q"][k]
        x, y, psi = to_world(model[:3].tolist(), log["x_OB"][k].tolist(), (q[0], q[1], q[2]))
        truth = log["target_q"][k]
        errors.append(math.hypot(x - truth[0], y - truth[1]))
        heading.append(abs(math.remainder(psi - truth[2], 2 * math.pi)))
    assert np.median(errors) < 0.05 and np.median(np.degrees(heading)) < 2.0
    assert max(errors) < 0.3


def test_a_low_board_is_known_to_the_estimate_and_the_dampers() -> None:
    """The fold scenario (its board hung low behind the vehicle), IPVS with the collision
    dampers: the IMM puts the vehicle where it stands, its frame on the floor, and the run's
    clearances are measured against the board where it hangs."""
    scenario = configure(load_scenario("arm_fold_static"), "ipvs+dt2c", seed=1,
                         camera="projected", duration_s=1.5)
    scenario.whole_body.collision_avoidance = True
    result, summary = run(scenario)
    log = result.log
    tracked = np.flatnonzero(log["t"] > 0.5)
    assert np.isfinite(log["predictor_model"][tracked, 6]).all()  # measurements fused
    height = log["predictor_model"][tracked, 5]
    assert np.abs(height).max() < 0.02  # {V} on the floor (the model's board: -0.55 m)
    for k in tracked:
        q = log["q"][k]
        x, y, _ = to_world(log["predictor_model"][k][:3].tolist(), log["x_OB"][k].tolist(),
                           (q[0], q[1], q[2]))
        x_V, y_V, _ = scenario.target.initial_pose
        assert math.hypot(x - x_V, y - y_V) < 0.03
    board = scenario.target.board
    clearances = distance_log(log["q"], log["target_q"], board)
    assert summary["min_robot_target_distance_m"] == clearances["robot_target_distance_m"].min()
    assert summary["error"] is None and summary["target_board"] == board
    # the goal's prediction on the vehicle as the board hangs, against the mast's
    right, wrong = (error_figures(prediction_errors(log, "ipvs", scenario.X_TCstar(),
                                                    board=b))["0.1"] for b in (board, None))
    assert right["median_m"] < 0.05 and wrong["median_m"] > 0.5


def test_prediction_errors_are_measured_for_every_horizon(ipvs_run) -> None:
    scenario, log, _ = ipvs_run
    figures = error_figures(prediction_errors(log, "ipvs", scenario.X_TCstar()))
    assert list(figures) == ["0.1", "0.2", "0.3", "0.4", "0.5"]
    assert all(f["n"] > 300 and 0.0 < f["median_m"] < f["p95_m"] < 0.5 for f in figures.values())
    with pytest.raises(ValueError, match="predictive"):
        prediction_errors(log, "avs", scenario.X_TCstar())


def test_prediction_command_reports_benchmark_and_study_folders(ipvs_run, tmp_path, capsys):
    _, log, _ = ipvs_run
    bench = tmp_path / "bench"
    (bench / "runs").mkdir(parents=True)
    np.savez(bench / "runs" / "ipvs+hmc_seed1.npz", **log)
    np.savez(bench / "runs" / "avs+hmc_seed1.npz", t=log["t"])  # not predictive: skipped
    position = {"mean": 1.5, "whole_run_all_mean": 1.6}
    (bench / "results.json").write_text(json.dumps(
        {"ipvs+hmc": {"runs": 1, "successes": 1, "position_m": position}}))
    cell = {"controller": "hmc", "turn_deg": 90.0, "radius_m": 1.0, "side": "left",
            "peak_speed": 1.5, "seed": 1, "success": True}
    records = [{**cell, "servo": servo, "strategy": f"{servo}+hmc",
                "rmse_to_settling_position_m": rmse,
                "prediction": {"0.1": {"rmse_m": rmse / 10}}}
               for servo, rmse in (("apvs", 1.0), ("ipvs", 0.9))]
    study = tmp_path / "study"
    study.mkdir()
    (study / "study.json").write_text(json.dumps({"grid": {}, "runs": records}))
    out = tmp_path / "prediction.json"
    assert main(["prediction", "--benchmark", str(bench), "--study", str(study),
                 "--out", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert list(figures["benchmarks"]["bench"]) == ["ipvs+hmc"]
    assert figures["benchmarks"]["bench"]["ipvs+hmc"]["prediction"]["0.1"]["n"] > 300
    assert figures["study"]["paired"]["hmc"] == {"cells": 1, "apvs_mean_m": 1.0,
                                                 "ipvs_mean_m": 0.9, "ipvs_lower": 1}
    assert "| ipvs+hmc |" in capsys.readouterr().out
    assert main(["prediction", "--study", str(tmp_path / "none")]) == 2


def test_the_committed_prediction_tables_are_the_commands_output():
    """docs/ipvs.md quotes `dt2c prediction`'s tables as its committed JSON has them."""
    root = Path(__file__).resolve().parents[1]
    doc = (root / "docs" / "ipvs.md").read_text()
    for name, benchmarks in (("prediction", {"benchmark_dynamic", "benchmark_static"}),
                             ("prediction_rendered", {"benchmark_dynamic_rendered"})):
        figures = json.loads((root / "docs" / "results" / "ipvs" / f"{name}.json").read_text())
        assert figures["markdown"] in doc
        assert set(figures["benchmarks"]) == benchmarks
