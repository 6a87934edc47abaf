"""``dt2c bench controller`` times every controller, vDT²C's dampers included."""

import json

import pytest

from dt2c_drake.bench import controller as bench_controller
from dt2c_drake.bench.controller import run
from dt2c_drake.cli import main as dt2c
from dt2c_drake.control.policies import CONTROLLERS


def test_every_controller_is_timed_and_vdt2c_against_dt2c(tmp_path, capsys):
    out = tmp_path / "controller.json"
    assert dt2c(["bench", "controller", "--steps", "300", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    results = json.loads(out.read_text())
    assert list(results) == list(CONTROLLERS)
    for controller, r in results.items():
        assert r["median_us"] > 0.0 and r["p99_us"] >= r["median_us"], controller
        assert r["failures"] == 0.0
        assert f"{controller:5s} median_us" in printed
    assert results["dt2c"]["damper_steps"] == 0.0 == results["hmc"]["damper_steps"]
    assert results["vdt2c"]["damper_steps"] > 0.0  # its dampers act in the benchmark's loop
    assert "against DT²C: median x" in printed


def test_the_collision_benchmark_brings_the_camera_within_the_dampers_reach():
    """``--collision``: the goal near a still board, so that the dampers act in the timed
    steps (the loop closes in from 4.5 m in about 10 s)."""
    r = run("hmc", 6000, collision=True)
    assert r["failures"] == 0.0
    assert r["collision_steps"] > 0.0
    assert r["final_distance_C_Cstar_m"] < 0.1


def test_a_target_closing_in_makes_the_dampers_ask_for_motion_away():
    """``--collision``'s closing case: after standing still the target drives at the robot,
    so that its dampers ask for motion away and each such row's fastest rate is an LP; every
    LP is answered (at its last optimum's vertex, after pivots, or by ProxQP) and no step
    fails."""
    r = run("dt2c", 5400, collision=True, closing=True)
    assert r["failures"] == 0.0
    assert r["guard_steps"] > 100.0
    assert r["fastest_rate_lps"] >= r["guard_steps"]
    answered = r["rate_lps_kept"] + r["rate_lps_pivoted"] + r["rate_lps_missed"]
    assert answered == r["fastest_rate_lps"]
    assert r["rate_lps_kept"] > r["rate_lps_missed"]
    assert r["guard_median_us"] > 0.0 and r["rows_active_p99_us"] > 0.0


def test_the_repeats_alternate_the_controllers_and_keep_every_run(tmp_path, monkeypatch,
                                                                  capsys):
    """``--collision --repeats K``: the near-board case K times per controller, one
    controller after another in each round (the host's drift spread over all), each run's
    figures kept with their median printed."""
    calls = []

    def recorded(controller, steps, **kwargs):
        calls.append((controller, kwargs.get("collision", False),
                      kwargs.get("closing", False)))
        return run(controller, steps, **kwargs)

    monkeypatch.setattr(bench_controller, "run", recorded)
    out = tmp_path / "controller.json"
    assert dt2c(["bench", "controller", "--steps", "50", "--collision", "--repeats", "3",
                 "--json", str(out)]) == 0
    near_board = [c for c, collision, closing in calls if collision and not closing]
    assert near_board == [*CONTROLLERS, *CONTROLLERS, *CONTROLLERS]
    results = json.loads(out.read_text())
    for controller in CONTROLLERS:
        repeats = results[f"{controller}+collision"]["repeats"]
        assert set(repeats) == {"rows_active_median_us", "rows_active_p99_us",
                                "rows_active_p99_cpu_us"}
        assert all(len(v) == 3 for v in repeats.values())
    assert "3 runs per controller (alternated)" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        dt2c(["bench", "controller", "--repeats", "0"])
