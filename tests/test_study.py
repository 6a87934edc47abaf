"""The loss study: the declared path family and its grids (``analysis.study``); ``dt2c study``'s
arguments, a tiny run and its resumption."""

import dataclasses
import json
import math

import numpy as np
import pytest

from dt2c_drake import parallel
from dt2c_drake.analysis.loss import FAILURE_CAUSES
from dt2c_drake.analysis.study import (
    EXIT_M,
    GRIDS,
    LEAD_IN_M,
    StudyCase,
    after_stop_s,
    grid_cases,
    study_scenario,
    summary_counts,
)
from dt2c_drake.cli import main as dt2c
from dt2c_drake.sim.scenario import load_scenario

SHIPPED = load_scenario("dynamic_target")
CASE = StudyCase(controller="hmc", servo="apvs", turn_deg=135.0, radius_m=2.0, side="right",
                 peak_speed=1.25, seed=3)

# The fields every run's record has.
RECORD_FIELDS = (
    "controller", "servo", "strategy", "turn_deg", "radius_m", "side", "peak_speed", "seed",
    "success", "failure_cause", "failure_time_s", "peak_bearing_deg", "peak_view_angle_deg",
    "undetected_s", "lost_max_s", "rmse_to_settling_position_m", "rmse_to_settling_yaw_deg",
    "rmse_position_m", "rmse_yaw_deg", "final_position_error_m", "final_yaw_error_deg",
    "qp_failures", "wall_s",
)
TINY = ["study", "--speeds", "2", "--angles", "45", "--radii", "0.5", "--sides", "left",
        "--seeds", "1", "--controllers", "dt2c", "--after-stop", "0.5", "--jobs", "1"]


def test_the_shipped_scenario_leaves_14_s_after_its_target_stops():
    assert after_stop_s(SHIPPED) == pytest.approx(14.0)


def test_a_study_run_is_the_shipped_scenario_on_its_path():
    scenario = study_scenario(SHIPPED, CASE, "projected", 14.0)
    trajectory = scenario.target.trajectory()
    arc = CASE.radius_m * math.radians(CASE.turn_deg)
    assert trajectory.length == pytest.approx(LEAD_IN_M + arc + EXIT_M, rel=1e-4)
    assert trajectory.peak_speed == pytest.approx(CASE.peak_speed)
    assert scenario.target.hold_s == SHIPPED.target.hold_s
    assert scenario.target.initial_pose == SHIPPED.target.initial_pose
    assert scenario.robot == SHIPPED.robot
    assert scenario.duration_s == pytest.approx(trajectory.end_time() + 14.0)
    assert (scenario.strategy.name, scenario.seed, scenario.camera_mode) == (
        "apvs+hmc", 3, "projected")
    end = trajectory.state(trajectory.end_time()).pose
    assert math.degrees(end[2] - SHIPPED.target.initial_pose[2]) == pytest.approx(-135.0,
                                                                                  abs=0.01)
    assert SHIPPED.target.waypoints == load_scenario("dynamic_target").target.waypoints


def test_the_key_names_every_parameter():
    keys = {CASE.key("projected", 14.0), CASE.key("rendered", 14.0), CASE.key("projected", 1.0)}
    for field, value in [("controller", "dt2c"), ("servo", "avs"), ("turn_deg", 90.0),
                         ("radius_m", 1.0), ("side", "left"), ("peak_speed", 1.5),
                         ("seed", 1)]:
        keys.add(dataclasses.replace(CASE, **{field: value}).key("projected", 14.0))
    keys.add(CASE.key("projected", 14.0, ["loss_policy=hold_fov"]))
    keys.add(CASE.key("projected", 14.0, ["whole_body.reference_scaling=slack_box"]))
    assert len(keys) == 12
    assert CASE.key("projected", 14.0, ()) == CASE.key("projected", 14.0)


def test_the_default_grid_has_every_axis_value():
    cases = grid_cases(GRIDS["default"])
    assert len(cases) == 3 * 4 * 4 * 2 * 1 * 3
    assert len(set(cases)) == len(cases)
    assert {c.strategy for c in cases} == {"apvs+dt2c", "apvs+hmc", "apvs+vdt2c"}


@pytest.mark.parametrize(("option", "value", "message"), [
    ("--speeds", "1.5,-1", "--speeds -1: must be positive"),
    ("--speeds", "fast", "--speeds 'fast': not a number"),
    ("--radii", "0", "--radii 0: must be positive"),
    ("--angles", "0", "--angles 0: must be in (0, 360] degrees"),
    ("--angles", "361", "--angles 361: must be in (0, 360] degrees"),
    ("--sides", "left,up", "--sides up: must be one of left, right"),
    ("--seeds", "one", "--seeds 'one': not an integer"),
    ("--controllers", "mpc", "--controllers mpc: must be one of dt2c, hmc"),
    ("--servos", "ibvs", "--servos ibvs: must be one of avs, apvs"),
    ("--jobs", "0", "--jobs 0: must be at least 1"),
    ("--after-stop", "-1", "--after-stop -1.0: must be >= 0"),
])
def test_bad_input_gives_one_line_naming_the_option_and_nothing_runs(option, value, message,
                                                                      tmp_path, capsys):
    out = tmp_path / "study"
    assert dt2c(["study", option, value, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def no_pool(*args, **kwargs):
    raise AssertionError("a run was started")


def test_plan_counts_the_runs_and_runs_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(parallel, "run_in_processes", no_pool)
    assert dt2c(["study", "--plan", "--out", str(tmp_path)]) == 0
    # the plan is printed only (it writes no study.json)
    assert "288 runs in the grid, 0 done" in capsys.readouterr().out
    assert not (tmp_path / "study.json").exists() and not any((tmp_path / "runs").iterdir())


@pytest.mark.slow
def test_a_tiny_study_writes_its_records_and_resumes(tmp_path, monkeypatch):
    out = tmp_path / "study"
    assert dt2c([*TINY, "--out", str(out)]) == 0
    result = json.loads((out / "study.json").read_text())
    assert result["grid"]["turns_deg"] == [45.0] and result["grid"]["after_stop_s"] == 0.5
    assert result["grid"]["runs"] == 1 and result["grid"]["overrides"] == []
    [record] = result["runs"]
    for field in RECORD_FIELDS:
        assert field in record, field
    assert record["strategy"] == "apvs+dt2c" and record["side"] == "left"
    assert record["success"] == (record["failure_cause"] is None)
    assert record["failure_cause"] in (None, *FAILURE_CAUSES)
    assert 0.0 <= record["peak_bearing_deg"] <= 180.0
    assert 0.0 <= record["peak_view_angle_deg"] <= 180.0
    assert record["sim_s"] == pytest.approx(record["duration_s"], abs=0.03)
    assert np.isfinite(record["rmse_to_settling_position_m"])
    run_file = out / "runs" / f"{record['key']}.json"
    assert run_file.exists()
    assert (out / "study_maps.png").stat().st_size > 10_000
    written = run_file.stat().st_mtime_ns
    # the same call again: the run is done, nothing starts, its record is kept as it was
    monkeypatch.setattr(parallel, "run_in_processes", no_pool)
    assert dt2c([*TINY, "--out", str(out)]) == 0
    again = json.loads((out / "study.json").read_text())
    assert again["grid"]["runs"] == 1 and again["runs"] == [record]
    assert run_file.stat().st_mtime_ns == written
    # a variant (--set) in the same folder: its own run (not one done), the scenario changed
    monkeypatch.undo()
    assert dt2c([*TINY, "--set", "loss_policy=hold_fov", "--out", str(out)]) == 0
    variant_study = json.loads((out / "study.json").read_text())
    assert variant_study["grid"]["runs"] == 1
    assert variant_study["grid"]["overrides"] == ["loss_policy=hold_fov"]
    [variant] = variant_study["runs"]
    assert variant["overrides"] == ["loss_policy=hold_fov"] and variant["key"] != record["key"]
    assert sorted(p.name for p in (out / "runs").glob("*.json")) == sorted(
        f"{key}.json" for key in (record["key"], variant["key"]))


def test_the_summary_counts_successes_and_causes_per_strategy_and_speed():
    records = [{"strategy": "apvs+dt2c", "peak_speed": 1.5, "success": ok, "failure_cause": c}
               for ok, c in [(True, None), (False, "left_fov"), (False, "too_oblique"),
                             (False, "left_fov")]]
    records.append({"strategy": "apvs+hmc", "peak_speed": 1.0, "success": False,
                    "failure_cause": "qp_failure"})
    [dt2c_counts, hmc] = summary_counts(records)  # sorted by strategy, then speed
    assert dt2c_counts == {"strategy": "apvs+dt2c", "peak_speed": 1.5, "runs": 4,
                           "successes": 1, "causes": {"left_fov": 2, "too_oblique": 1}}
    assert list(dt2c_counts["causes"]) == ["left_fov", "too_oblique"]  # the most frequent first
    assert hmc == {"strategy": "apvs+hmc", "peak_speed": 1.0, "runs": 1, "successes": 0,
                   "causes": {"qp_failure": 1}}
