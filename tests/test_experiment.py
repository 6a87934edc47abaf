"""The whole pipeline in closed loop (short runs), the ``dt2c`` commands and their outputs."""

import json
import re

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from dt2c_drake.analysis.benchmark import write_report
from dt2c_drake.analysis.loss import bearing_deg, board_view_angle_deg
from dt2c_drake.analysis.metrics import pose_errors, run_summary
from dt2c_drake.analysis.report import markdown_report
from dt2c_drake.cli import main as dt2c
from dt2c_drake.control.controller import WholeBodyController
from dt2c_drake.experiment import build_experiment, configure, run, simulate
from dt2c_drake.params import paper_params
from dt2c_drake.sim.camera import EyeInHandCamera
from dt2c_drake.sim.scenario import load_scenario
from dt2c_drake.sim.visualization import Playback

SUMMARY_KEYS = ("success", "lost_max_s", "final_position_error_m", "final_yaw_error_deg",
                "rmse_position_m", "rmse_yaw_deg", "wall_s", "sim_s")


@pytest.fixture(scope="module")
def static_runs() -> dict[str, dict]:
    """Six seconds of the static scenario, projected camera, DT²C and HMC (APVS), and both
    with the reference scaled by ``slack_box`` (``<strategy>/slack_box``)."""
    logs = {}
    for strategy in ("apvs+dt2c", "apvs+hmc"):
        for scaling in ("exact", "slack_box"):
            scenario = configure(
                load_scenario("static_target", [f"whole_body.reference_scaling={scaling}"]),
                strategy, camera="projected", duration_s=6.0)
            key = strategy if scaling == "exact" else f"{strategy}/slack_box"
            logs[key] = simulate(build_experiment(scenario)).log
    return logs


@pytest.mark.slow
@pytest.mark.parametrize("strategy", ["apvs+dt2c", "apvs+hmc"])
def test_closed_loop_approaches_the_static_target_keeping_it_in_view(static_runs, strategy):
    log = static_runs[strategy]
    e = pose_errors(log)["position_m"]
    assert e[0] == pytest.approx(4.1, abs=0.01)
    assert e[-1] < 1.0  # most of the way to {C*} in 6 s (the base's 1 m/s bound)
    assert np.all(log["target_in_image"])
    assert np.nanmax(log["detection_age_s"][log["t"] > 0.2]) < 0.2
    assert log["qp_failures"][-1] == 0


@pytest.mark.slow
def test_the_log_holds_every_sample_not_the_last_one(static_runs):
    # Each signal is copied when sampled (the context's values change in place).
    log = static_runs["apvs+dt2c"]
    scenario = load_scenario("static_target")
    np.testing.assert_allclose(log["p_WB"][0][:2], scenario.perturbed_base_pose()[:2],
                               atol=1e-9)
    for key in ("p_WB", "p_WC", "R_WC", "B_v_E", "velocity_command"):
        assert np.ptp(log[key], axis=0).max() > 1e-3, key  # the robot moved: rows differ
    assert np.all(np.diff(log["t"]) > 0.0)
    # {C*} is fixed to the target: seen from {T} it is X_TC* at every sample
    X_TCstar = paper_params().frames.X_TCstar()
    for k in range(log["t"].size):
        X_WT = RigidTransform(RotationMatrix(log["R_WT"][k]), log["p_WT"][k])
        X_WCstar = RigidTransform(RotationMatrix(log["R_WCstar"][k]), log["p_WCstar"][k])
        np.testing.assert_allclose((X_WT.inverse() @ X_WCstar).GetAsMatrix4(), X_TCstar,
                                   atol=1e-12)


@pytest.mark.slow
def test_far_from_the_target_dt2c_turns_the_camera_toward_it(static_runs):
    # The static target starts 17 degrees off the optical axis; DT²C's FoV terms (Sec. IV-C)
    # turn the camera toward {T} while the robot is still far (||e_p|| > d0), as long as the
    # joints are not all spent on an unreachable reference: with the reference scaled until
    # the slack alone realises it, throughout; scaled only as far as the bounds need (the
    # 2.5 m/s of 4.1 m are beyond them), once it is reachable again.
    for key, reachable_after_s in (("apvs+dt2c/slack_box", 2.0), ("apvs+dt2c", 4.0)):
        log = static_runs[key]
        bearing = bearing_deg(log["p_WC"], log["R_WC"], log["p_WT"])
        assert bearing[0] > 15.0
        far = pose_errors(log)["position_m"] > 1.0
        assert np.all(bearing[(log["t"] > reachable_after_s) & far] < 16.0), key
        assert np.all(bearing[(log["t"] > 2.0) & far] < 6.0) == (key.endswith("slack_box"))


@pytest.mark.slow
def test_the_exact_factor_approaches_sooner_and_leaves_hmc_unchanged(static_runs):
    # DT²C's reference, unreachable at first, is realised as far as the bounds allow instead
    # of cut down to what the slack alone could realise; HMC's slack bounds (+-10) realise
    # it either way (the same path to 0.01 mm: where a damper keeps qdot = 0 out of the box,
    # "exact" solves its linear program, "slack_box" keeps the factor 1).
    t = static_runs["apvs+dt2c"]["t"]
    at_2s = np.searchsorted(t, 2.0)
    e_exact = pose_errors(static_runs["apvs+dt2c"])["position_m"][at_2s]
    e_slack_box = pose_errors(static_runs["apvs+dt2c/slack_box"])["position_m"][at_2s]
    assert e_exact < e_slack_box - 0.2
    at_1s = np.searchsorted(t, 1.0)  # the reference is beyond the bounds there: both scaled
    scale_exact = static_runs["apvs+dt2c"]["reference_scale"][at_1s]
    scale_slack_box = static_runs["apvs+dt2c/slack_box"]["reference_scale"][at_1s]
    assert scale_slack_box < scale_exact < 1.0
    assert np.all(static_runs["apvs+dt2c"]["reference_scale"][-50:] == 1.0)  # near: none
    np.testing.assert_allclose(static_runs["apvs+hmc"]["p_WC"],
                               static_runs["apvs+hmc/slack_box"]["p_WC"], atol=1e-5)


@pytest.mark.slow
def test_hmc_aligns_with_Cstar_sooner_than_dt2c_on_the_static_target(static_runs):
    # The paper's static result (Sec. VI-A): DT²C's yaw RMSE is higher than HMC's, because
    # DT²C centres the target while far and turns to {C*}'s orientation only near it: so it
    # is with the reference scaled until the slack alone realises it (which leaves DT²C's
    # arm free for the FoV terms), and the other way round with the exact factor.
    rmse = {s: np.sqrt(np.mean(pose_errors(log)["yaw_deg"] ** 2))
            for s, log in static_runs.items()}
    assert rmse["apvs+dt2c/slack_box"] > 1.2 * rmse["apvs+hmc"]
    assert rmse["apvs+dt2c"] < rmse["apvs+hmc"]


@pytest.mark.slow
def test_rendered_camera_detects_the_target_in_closed_loop(monkeypatch):
    scenario = configure(load_scenario("dynamic_target"), "avs+dt2c", camera="rendered",
                         duration_s=1.0)
    renders = []
    render = EyeInHandCamera._render
    monkeypatch.setattr(EyeInHandCamera, "_render",
                        lambda self, *args: renders.append(1) or render(self, *args))
    experiment = build_experiment(scenario)
    result = simulate(experiment)
    assert len(renders) == 30  # one per frame
    assert result.error is None
    log = result.log
    assert np.mean(log["detection_valid"][log["t"] > 0.1]) > 0.9
    assert np.max(log["markers_used"]) == 4
    assert run_summary(log)["lost_max_s"] < 0.2
    # the camera renders the region of interest the detector asks for: all 29 frames after
    # the first of the 30 in [0, 1) s (every marker is seen from the start), none missed one
    detector = experiment.detector
    assert detector.region_counts(detector.GetMyContextFromRoot(result.context)) == (29, 0)
    e = pose_errors(log)["position_m"]
    assert e[-1] < e[0] - 0.3  # it has started to move toward {C*}


@pytest.mark.slow
def test_run_command_writes_summary_time_series_plot_and_playback(tmp_path, capsys):
    out = tmp_path / "run"
    html = tmp_path / "playback.html"
    code = dt2c(["run", "static_target", "--camera", "projected", "--duration", "1.0",
                 "--seed", "2", "--out", str(out), "--record", str(html)])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in SUMMARY_KEYS:
        assert key in summary
    assert summary["sim_s"] == pytest.approx(1.0, abs=0.03) and summary["seed"] == 2
    assert (summary["scenario"], summary["strategy"], summary["camera"]) == (
        "static_target", "apvs+dt2c", "projected")
    # the simulation's CPU time: one thread with the projected camera, so at most its wall time
    assert 0.0 < summary["cpu_s"] <= summary["wall_s"] + 0.05
    assert summary["success"] is False  # one second is not enough to reach {C*}
    assert summary["failure_reasons"]
    with np.load(out / "timeseries.npz") as data:
        assert data["t"].shape[0] >= 50 and data["R_WC"].shape[1:] == (3, 3)
    assert (out / "run.png").stat().st_size > 10_000
    assert (out / "visibility.png").stat().st_size > 10_000
    text = html.read_text()
    assert "<html" in text.lower() and "meshcat" in text.lower() and len(text) > 100_000
    assert "summary.json" in capsys.readouterr().out  # where it wrote the summary


@pytest.mark.parametrize("argv, message", [
    (["run", "no_such_scenario"], "no_such_scenario: no such file"),
    (["run", "static_target", "--strategy", "pbvs+mpc"], "unknown strategy 'pbvs+mpc'"),
    (["benchmark", "static_target", "--strategies", "avs+qp"], "unknown strategy 'avs+qp'"),
    (["run", "static_target", "--seed", "-1"], "command line: key 'seed': must be >= 0, got -1"),
    (["run", "static_target", "--duration", "0"], "key 'duration_s': must be > 0, got 0.0"),
    (["profile", "static_target", "--duration", "0"],
     "key 'duration_s': must be > 0, got 0.0"),
    (["bench", "speed", "static_target", "--duration", "-1"], "key 'duration_s': must be > 0"),
    (["benchmark", "static_target", "--duration", "nan"], "key 'duration_s': must be > 0, got nan"),
    (["sweep", "--duration", "-2"], "key 'duration_s': must be > 0, got -2.0"),
    (["bench", "vision", "--frames", "0"], "--frames and --projected must be at least 1"),
    (["benchmark", "static_target", "--set", "detector.method=foo"],
     "key 'detector.method': expected one of ['board', 'markers'], got 'foo'"),
])
def test_bad_input_gives_one_clear_line_and_a_non_zero_exit(argv, message, capsys):
    assert dt2c(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_unusable_output_places_fail_before_the_run(tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    assert dt2c(["run", "static_target", "--out", str(a_file)]) == 2
    err = capsys.readouterr().err
    assert str(a_file) in err and len(err.strip().splitlines()) == 1
    assert dt2c(["run", "static_target", "--out", str(tmp_path / "out"),
                 "--record", str(tmp_path)]) == 2
    assert f"--record {tmp_path}: is a folder" in capsys.readouterr().err
    assert not (tmp_path / "out" / "summary.json").exists()  # nothing ran


@pytest.mark.slow
def test_a_playback_that_cannot_be_written_keeps_the_run(tmp_path, capsys, monkeypatch):
    def disk_full(self, filename):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Playback, "save", disk_full)
    out = tmp_path / "run"
    assert dt2c(["run", "static_target", "--camera", "projected", "--duration", "0.2",
                 "--out", str(out), "--record", str(tmp_path / "playback.html")]) == 1
    assert json.loads((out / "summary.json").read_text())["sim_s"] == pytest.approx(0.2)
    assert (out / "timeseries.npz").exists() and (out / "run.png").exists()
    assert "the playback could not be written" in capsys.readouterr().err


def test_bad_scenario_file_is_named(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("strategy: {servo: pbvs}\n")
    assert dt2c(["run", str(bad)]) == 2
    assert f"{bad}: key 'strategy.servo'" in capsys.readouterr().err


@pytest.mark.slow
def test_benchmark_writes_results_table_and_plot(tmp_path):
    out = tmp_path / "bench"
    code = dt2c(["benchmark", "static_target", "--strategies", "apvs+dt2c,avs+hmc", "--runs",
                 "1", "--jobs", "2", "--camera", "projected", "--duration", "0.5",
                 "--set", "detector.method=markers", "--out", str(out)])
    assert code == 0
    results = json.loads((out / "results.json").read_text())
    assert results["complete"] is True
    assert results["overrides"] == ["detector.method=markers"]
    for strategy in ("apvs+dt2c", "avs+hmc"):
        entry = results[strategy]
        assert entry["runs"] == 1 and entry["successes"] == 0  # half a second: not there yet
        for metric in ("position_m", "roll_deg", "pitch_deg", "yaw_deg"):
            assert {"mean", "sd", "whole_run_mean", "whole_run_sd"} <= set(entry[metric])
    # the table is the one of results.json
    assert (out / "table.md").read_text() == markdown_report(
        {s: results[s] for s in ("apvs+dt2c", "avs+hmc")})
    assert (out / "strategies.png").exists()


def test_an_interrupted_benchmark_keeps_the_runs_it_finished(tmp_path):
    out = tmp_path / "bench"
    (out / "runs").mkdir(parents=True)
    scenario = configure(load_scenario("static_target"), "avs+dt2c", seed=1,
                         camera="projected", duration_s=0.3)
    result, summary = run(scenario)
    np.savez_compressed(out / "runs" / "avs+dt2c_seed1.npz", **result.log)
    (out / "runs" / "avs+dt2c_seed1.json").write_text(json.dumps(summary))
    table = write_report(out, ["avs+dt2c", "apvs+hmc"], complete=False)
    results = json.loads((out / "results.json").read_text())
    assert results["complete"] is False
    assert table["avs+dt2c"]["runs"] == 1 and "apvs+hmc" not in table


@pytest.mark.slow
def test_sweep_writes_one_result_per_run(tmp_path):
    out = tmp_path / "sweep"
    code = dt2c(["sweep", "--strategies", "apvs+dt2c", "--speeds", "0.5,2.0", "--paths", "1",
                 "--duration", "0.5", "--jobs", "2", "--out", str(out)])
    assert code == 0
    results = json.loads((out / "sweep.json").read_text())
    assert sorted(r["peak_speed"] for r in results) == [0.5, 2.0]
    assert (out / "sweep.png").exists()


def test_profile_reports_every_stage_and_restores_the_callbacks(capsys):
    from dt2c_drake.control.controller import WholeBodyController

    original = WholeBodyController.__dict__["_update"]
    assert dt2c(["profile", "static_target", "--camera", "projected", "--duration", "0.2"]) == 0
    out = capsys.readouterr().out
    for stage in ("WholeBodyController._update", "AdaptivePbvs._update",
                  "TargetPredictor._update",
                  "plant step and Drake"):
        assert stage in out
    assert WholeBodyController.__dict__["_update"] is original
    assert "rendered frames" not in out  # projected: no images


def test_profile_of_the_rendered_camera_counts_its_regions_of_interest(capsys):
    assert dt2c(["profile", "dynamic_target", "--duration", "0.3"]) == 0
    out = capsys.readouterr().out
    # frames at 0, 1/30, ..., 8/30 s: the first whole, the others in a region
    assert re.search(r"rendered frames: 9, 8 of them in a region of interest \(0 of those", out)


def test_bench_speed_prints_every_run_and_the_median(capsys):
    assert dt2c(["bench", "speed", "static_target", "--camera", "projected", "--duration",
                 "0.2", "--runs", "2"]) == 0
    out = capsys.readouterr().out
    factors = [float(x) for x in re.findall(r"\(([\d.]+)x real time\)", out)]
    assert len(factors) == 2 and all(f > 0 for f in factors)
    median = float(re.search(r"median ([\d.]+)x", out).group(1))
    assert min(factors) - 0.01 <= median <= max(factors) + 0.01
    # each run's CPU time: single-threaded with the projected camera, so at most its wall time
    times = re.findall(r"simulated in ([\d.]+) s .*; CPU ([\d.]+) s \([\d.]+x, [\d.]+ cores\)",
                       out)
    assert len(times) == 2 and all(0.0 < float(cpu) <= float(wall) + 0.05 for wall, cpu in times)
    assert "simulated time per CPU second: median" in out
    assert dt2c(["bench", "speed", "static_target", "--runs", "0"]) == 2


@pytest.mark.slow
def test_vdt2c_turns_an_oblique_board_toward_the_camera_and_keeps_it_detected():
    # The static target turned so that the board is seen 58 degrees from its normal at the
    # start, 6 s, projected camera. vDT²C's detectability task moves the camera round toward
    # the board's normal; DT²C drives straight for {C*} and the board stays oblique.
    logs = {}
    for strategy in ("apvs+vdt2c", "apvs+dt2c"):
        scenario = configure(
            load_scenario("static_target", ["target.initial_pose=[5.762, 1.6, 1.25]"]),
            strategy, camera="projected", duration_s=6.0)
        logs[strategy] = simulate(build_experiment(scenario)).log
    alpha = {s: board_view_angle_deg(log["p_WC"], log["p_WT"], log["R_WT"])
             for s, log in logs.items()}
    assert alpha["apvs+vdt2c"][0] == pytest.approx(57.6, abs=0.5)
    assert np.all(alpha["apvs+vdt2c"] < 60.0)
    assert alpha["apvs+vdt2c"][-1] < 30.0
    assert alpha["apvs+vdt2c"][-1] < alpha["apvs+dt2c"][-1] - 15.0
    assert np.mean(logs["apvs+vdt2c"]["detection_valid"]) > 0.9
    assert logs["apvs+vdt2c"]["qp_failures"][-1] == 0


@pytest.mark.parametrize("message, kept", [
    ("Failure at geometry/proximity/distance_to_shape_touching.cc:122", True),
    ("a real exit", False)])
def test_a_failed_drake_check_ends_the_run_keeping_its_log(monkeypatch, message, kept):
    """pydrake raises a failed DRAKE_DEMAND as SystemExit ("Failure at ..."): the run ends
    there with the error reported and the log kept; any other SystemExit still exits."""
    update = WholeBodyController._update

    def failing(self, context, state):
        if context.get_time() >= 0.2:
            raise SystemExit(message)
        return update(self, context, state)

    monkeypatch.setattr(WholeBodyController, "_update", failing)  # before its event is declared
    experiment = build_experiment(configure(load_scenario("static_target"), "apvs+dt2c",
                                            camera="projected", duration_s=0.5))
    if not kept:
        with pytest.raises(SystemExit):
            simulate(experiment)
        return
    result = simulate(experiment)
    assert result.error.startswith("simulation stopped at t = 0.2") and message in result.error
    assert 0.15 < result.log["t"][-1] <= 0.2 + 1e-9
