"""Target-loss recovery (``loss_policy: recover``): the phases, the search's twist, and the
closed loop through an occlusion and through a search that fails."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dt2c_drake import parallel
from dt2c_drake.analysis.metrics import pose_errors, success_failures
from dt2c_drake.cli import main as dt2c
from dt2c_drake.commands.recovery import table_lines
from dt2c_drake.control.recovery import LossPhase, loss_phase, predicted_position, search_twist
from dt2c_drake.experiment import configure, run
from dt2c_drake.params import RecoveryParams, paper_params
from dt2c_drake.sim.scenario import load_scenario

P = paper_params().pbvs
RECOVERY = RecoveryParams(coast_s=0.5, search_s=5.0)


def test_the_phases_of_a_loss():
    def phases(recovery, can_coast):
        return [loss_phase(age, 0.25, recovery, can_coast)
                for age in (0.0, 0.25, 0.3, 0.75, 0.8, 5.75, 5.8, math.nan)]

    T, C, S, L = LossPhase.TRACKING, LossPhase.COASTING, LossPhase.SEARCHING, LossPhase.LOST
    assert phases(None, True) == [T, T, L, L, L, L, L, L]  # the paper's: a loss is final
    assert phases(RECOVERY, True) == [T, T, C, C, S, S, L, L]
    assert phases(RECOVERY, False) == [T, T, S, S, S, L, L, L]  # AVS: nothing to coast on


def test_the_predicted_position_is_carried_on_over_the_horizon_then_held():
    assert predicted_position((1.0, 2.0, 0.5), (1.0, -1.0, 0.0), 0.5, 0.75) == (1.5, 1.5, 0.5)
    assert predicted_position((1.0, 2.0, 0.5), (1.0, -1.0, 0.0), 3.0, 0.75) == (
        1.75, 1.25, 0.5)


def _angle_to_axis(p: np.ndarray) -> float:
    return math.atan2(math.hypot(p[0], p[1]), p[2])


@settings(max_examples=100, deadline=None)
@given(x=st.floats(-5.0, 5.0), y=st.floats(-5.0, 5.0), z=st.floats(-5.0, 5.0))
def test_the_search_turns_the_optical_axis_toward_the_target(x, y, z):
    p = np.array([x, y, z])
    omega = np.array(search_twist((x, y, z), P.k_o))
    if math.hypot(x, y) < 1e-6:
        assert np.linalg.norm(omega) < 1e-3
        return
    assert omega[2] == 0.0  # no roll about the optical axis
    theta = _angle_to_axis(p)
    assert np.linalg.norm(omega) <= P.k_o.k_o_max * theta + 1e-12  # eq. (14b)'s gain bound
    # a short turn by omega: the point, fixed in {W}, moves in {C} by -omega x p
    p_after = p - 1e-4 * np.cross(omega, p)
    assert _angle_to_axis(p_after) < theta


def _occluded_run(policy: str, occlusion: list[float], duration_s: float | None = None):
    scenario = load_scenario("dynamic_target", [
        f"loss_policy={policy}", f"faults.occlusions=[{occlusion}]"])
    return run(configure(scenario, "apvs+dt2c", 1, "projected", duration_s))


@pytest.mark.slow
def test_recover_reacquires_after_an_occlusion_where_stop_does_not():
    """The issue's check, with APVS + DT2C on the paper's dynamic path: a 2 s occlusion from
    11 s. With ``stop`` the robot stops and never sees the target again (not even by the
    lenient criterion); with ``recover`` it coasts, searches, re-acquires and converges."""
    E = paper_params().experiments
    (stop, stop_summary), (recover, recover_summary) = (
        _occluded_run(policy, [11.0, 2.0]) for policy in ("stop", "recover"))
    assert not stop_summary["success"]
    e = pose_errors(stop.log)
    assert success_failures(0.0, float(e["position_m"][-1]), float(e["yaw_deg"][-1]), E,
                            float(stop.log["detection_age_s"][-1]))  # neither re-acquired
    assert recover_summary["success"], recover_summary["failure_reasons"]
    assert recover_summary["lost_max_s"] > E.success_lost_max_s  # the loss did last
    phases = set(np.unique(recover.log["servo_phase"]).astype(int))
    assert {LossPhase.COASTING, LossPhase.SEARCHING} <= phases


@pytest.mark.slow
def test_a_failed_search_stops_the_robot():
    """The board hidden for good from 8 s: coasting, a search of ``search_s``, then zero."""
    result, summary = _occluded_run("recover", [8.0, 100.0], duration_s=15.5)
    log, t = result.log, result.log["t"]
    phase = log["servo_phase"]
    after = t > 8.0 + 0.1
    order = [int(p) for k, p in enumerate(phase[after]) if k == 0 or p != phase[after][k - 1]]
    assert order == [LossPhase.TRACKING, LossPhase.COASTING, LossPhase.SEARCHING,
                     LossPhase.LOST]
    lost_at = t[np.flatnonzero(phase == LossPhase.LOST)[-1]]
    give_up = t[after][np.flatnonzero(phase[after] == LossPhase.LOST)[0]]
    assert give_up == pytest.approx(8.0 + P.lost_timeout_s + P.recovery.coast_s
                                    + P.recovery.search_s, abs=0.15)
    assert lost_at == t[-1]
    assert np.all(log["velocity_command"][t > give_up + 0.05] == 0.0)
    assert not summary["success"]


def test_the_reliability_page_shows_the_committed_recovery_results():
    """docs/reliability.md's table is the committed recovery.json's (dt2c recovery's table)."""
    root = Path(__file__).resolve().parents[1]
    results = json.loads((root / "docs/results/recovery/recovery.json").read_text())
    table = "\n".join(table_lines(results["runs"], results["strategies"],
                                  results["durations_s"]))
    assert table in (root / "docs/reliability.md").read_text()
    assert len(results["runs"]) == 150


@pytest.mark.parametrize("option, value", [("--durations", "1,x"), ("--durations", "-1"),
                                           ("--runs", "0"), ("--strategies", "apvs+nope")])
def test_bad_recovery_options_are_named_and_nothing_runs(option, value, capsys, monkeypatch,
                                                         tmp_path):
    def no_pool(*args, **kwargs):
        raise AssertionError("a run was started")

    monkeypatch.setattr(parallel, "run_in_processes", no_pool)
    assert dt2c(["recovery", option, value, "--out", str(tmp_path)]) == 2
    assert value.split(",")[-1] in capsys.readouterr().err
