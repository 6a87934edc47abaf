"""The fault-injection campaign (``analysis.stress``, ``dt2c stress``): its draws, its
invariants' checks, a crash recorded, a tiny campaign and its resumption."""

import json
import math

import numpy as np
import pytest

from dt2c_drake import parallel
from dt2c_drake.analysis import stress
from dt2c_drake.analysis.stress import (
    FAULT_RANGES,
    PEAK_SPEED_MPS,
    START_OFFSET,
    TURN_DEG,
    VIOLATIONS,
    campaign_counts,
    check_invariants,
    draw_case,
    stress_one,
    stress_scenario,
)
from dt2c_drake.cli import main as dt2c
from dt2c_drake.control.controller import STATUS_STOPPED
from dt2c_drake.control.pbvs import SERVOS
from dt2c_drake.control.policies import CONTROLLERS
from dt2c_drake.models import N
from dt2c_drake.params import paper_params
from dt2c_drake.sim.scenario import load_scenario

BASE = load_scenario("dynamic_target")


def no_pool(*args, **kwargs):
    raise AssertionError("a run was started")


def test_the_draws_are_reproducible_within_their_ranges_and_cover_the_choices():
    cases = [draw_case(7, i, BASE) for i in range(120)]
    assert [draw_case(7, i, BASE) for i in range(3)] == cases[:3]
    assert draw_case(8, 0, BASE) != cases[0]
    assert len({c.strategy for c in cases}) == len(SERVOS) * len(CONTROLLERS)
    assert {c.loss_policy for c in cases} == {"stop", "recover"}
    assert len({c.seed for c in cases}) == len(cases)
    for c in cases:
        assert TURN_DEG[0] <= c.turn_deg <= TURN_DEG[1]
        assert PEAK_SPEED_MPS[0] <= c.peak_speed <= PEAK_SPEED_MPS[1]
        assert all(abs(o) <= m for o, m in zip(c.start_offset, START_OFFSET, strict=True))
        f = c.faults
        assert f.drop_probability <= FAULT_RANGES["drop_probability"][1]
        assert f.extra_latency_s <= FAULT_RANGES["extra_latency_s"][1]
        assert all(1 <= len(o.markers) <= 3 for o in f.marker_occlusions)
        scenario = stress_scenario(BASE, c, "projected", 1.0)  # validates
        assert scenario.robot_target_contact and scenario.loss_policy == c.loss_policy
        assert scenario.robot.base_pose[0] == pytest.approx(c.start_offset[0])
    # each kind of fault is on in about half of the runs
    on = np.mean([[bool(c.faults.occlusions), bool(c.faults.controller_stalls),
                   c.faults.outlier_probability > 0] for c in cases], axis=0)
    assert np.all((on > 0.3) & (on < 0.7))


def _clean_log(k: int = 50) -> tuple[dict, dict]:
    control = {"t": np.arange(k) * 0.002, "velocity_command": np.zeros((k, N)),
               "qp_status": np.zeros(k), "reference_scale": np.ones(k),
               "qp_failures": np.zeros(k), "q": np.zeros((k, N)), "v": np.zeros((k, N))}
    return control, {"robot_target_contacts": np.zeros(k)}


@pytest.mark.parametrize("violation", [
    "nonfinite", "velocity_bound_violations", "joint_limit_violations",
    "unanswered_qp_failures", "uncounted_qp_failure", "contacts"])
def test_each_invariant_is_caught(violation):
    control, log = _clean_log()
    assert check_invariants(control, log) == dict.fromkeys(VIOLATIONS[1:], 0)
    kappa = paper_params().whole_body_qp.kappa_plus
    expected = violation
    if violation == "nonfinite":
        control["v"][3, 4] = np.nan
    elif violation == "velocity_bound_violations":
        control["velocity_command"][5, 0] = kappa[0] + 1e-6
    elif violation == "joint_limit_violations":
        control["q"][7, 4] = 2.0 * math.pi + 0.01  # the arm's limits are +-2 pi
    elif violation == "unanswered_qp_failures":
        control["qp_status"][9], control["qp_failures"][9:] = 2.0, 1.0
        control["velocity_command"][9, 3] = 0.1
    elif violation == "uncounted_qp_failure":
        control["qp_status"][9] = 1.0  # failed with a zero command, but not counted
        expected = "unanswered_qp_failures"
    else:
        log["robot_target_contacts"][20] = 2.0
    counts = check_invariants(control, log)
    assert counts[expected] == 1
    assert sum(counts.values()) == 1


def test_a_stopped_controller_and_a_counted_failure_violate_nothing():
    control, log = _clean_log()
    control["qp_status"][:10] = STATUS_STOPPED
    control["qp_status"][20], control["qp_failures"][20:] = 2.0, 1.0  # failed, zero, counted
    assert sum(check_invariants(control, log).values()) == 0


def test_an_exception_in_a_run_is_recorded_as_a_crash(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(stress, "run", broken)
    record = stress_one(draw_case(0, 0, BASE), "projected", 1.0)
    assert record["outcome"] == "crash" and record["violations"]["crash"] == 1
    assert "RuntimeError: boom" in record["error"] and "traceback" in record
    assert campaign_counts([record])["crashes"] == 1


@pytest.mark.parametrize("option, value", [("--runs", "0"), ("--jobs", "0"), ("--seed", "-1"),
                                           ("--after-stop", "-1")])
def test_bad_options_are_named_and_nothing_runs(option, value, capsys, monkeypatch, tmp_path):
    monkeypatch.setattr(parallel, "run_in_processes", no_pool)
    assert dt2c(["stress", option, value, "--out", str(tmp_path)]) == 2
    assert option in capsys.readouterr().err


@pytest.mark.slow
def test_a_tiny_campaign_writes_its_counts_and_resumes(tmp_path, monkeypatch, capsys):
    # seed 18: a short run (11.7 s simulated)
    command = ["stress", "--runs", "1", "--jobs", "1", "--seed", "18", "--after-stop", "0.5",
               "--out", str(tmp_path)]
    assert dt2c(command) == 0
    result = json.loads((tmp_path / "stress.json").read_text())
    for key in ("runs", "crashes", "nonfinite", "velocity_bound_violations",
                "joint_limit_violations", "unanswered_qp_failures", "contacts", "successes"):
        assert key in result
    assert result["runs"] == 1 and result["crashes"] == 0
    [run] = result["per_run"]
    assert run["seed"] == draw_case(18, 0, BASE).seed and run["outcome"] in ("success", "failure")
    assert set(run["violations"]) == set(VIOLATIONS) and run["faults"] is not None
    assert "runs 1 crashes 0" in capsys.readouterr().out
    monkeypatch.setattr(parallel, "run_in_processes", no_pool)  # done: nothing runs again
    assert dt2c(command) == 0
    assert json.loads((tmp_path / "stress.json").read_text())["per_run"] == [run]
