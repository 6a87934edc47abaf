"""Scenario files: the shipped ones match the paper, bad ones fail with one clear message."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder

from dt2c_drake.analysis.metrics import camera_angles
from dt2c_drake.config import ConfigError
from dt2c_drake.params import paper_params
from dt2c_drake.sim.plant import add_station
from dt2c_drake.sim.scenario import DIAGRAMS_DIR, load_scenario, parse_strategy


def _initial_poses(name: str) -> tuple[RigidTransform, RigidTransform]:
    """(X_WC, X_WT) at the start of the shipped scenario ``name``."""
    scenario = load_scenario(name)
    builder = DiagramBuilder()
    station = add_station(builder, scenario)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    truth_context = station.ground_truth.GetMyContextFromRoot(context)
    return (station.ground_truth.X_WC.Eval(truth_context),
            station.ground_truth.X_WT.Eval(truth_context))


def _initial_distance_C_Cstar(name: str) -> float:
    X_WC, X_WT = _initial_poses(name)
    X_WCstar = X_WT @ RigidTransform(paper_params().frames.X_TCstar())
    return float(np.linalg.norm(X_WCstar.translation() - X_WC.translation()))


def test_scenarios_start_from_the_same_documented_home_pose():
    """The home pose of the scenario files' comment: whole degrees, the camera 1.2 m high,
    0.8 m ahead, image rows level, pitched down onto the dynamic target's centre: not level
    like {C*}, so that no error starts inside its settling tolerance by construction."""
    arms = {name: load_scenario(name).robot.arm_q for name in ("static_target", "dynamic_target")}
    assert arms["static_target"] == arms["dynamic_target"]
    np.testing.assert_allclose(np.degrees(arms["dynamic_target"]),
                               np.round(np.degrees(arms["dynamic_target"])), atol=1e-3)
    X_WC, X_WT = _initial_poses("dynamic_target")
    p_WC, R_WC = X_WC.translation(), X_WC.rotation().matrix()
    assert p_WC[2] == pytest.approx(1.2, abs=0.01) and p_WC[0] == pytest.approx(0.8, abs=0.01)
    heading, elevation, bank = (float(a[0]) for a in camera_angles(R_WC[None]))
    assert elevation == pytest.approx(-2.8, abs=0.1)  # pitched down ...
    assert abs(bank) < 0.1 and abs(heading) < 0.1
    p_CT = X_WC.inverse() @ X_WT.translation()  # ... onto {T}: within half a degree
    assert np.degrees(np.arctan2(np.hypot(p_CT[0], p_CT[1]), p_CT[2])) < 0.5
    assert abs(elevation - camera_angles(
        (X_WT @ RigidTransform(paper_params().frames.X_TCstar())).rotation().matrix()[None]
    )[1][0]) > paper_params().experiments.settling_tolerance_angle_deg


def test_static_scenario_matches_the_paper():
    assert _initial_distance_C_Cstar("static_target") == pytest.approx(
        paper_params().experiments.static_initial_distance_m, abs=0.005)
    assert load_scenario("static_target").target.trajectory().is_static


def test_dynamic_scenario_matches_the_paper():
    experiments = paper_params().experiments
    scenario = load_scenario(DIAGRAMS_DIR / "dynamic_target.yaml")
    assert _initial_distance_C_Cstar("dynamic_target") == pytest.approx(
        experiments.dynamic_initial_distance_m, abs=0.005)
    trajectory = scenario.target.trajectory()
    assert scenario.target.hold_s == experiments.dynamic_hold_s
    assert scenario.target.duration_s == experiments.dynamic_duration_s
    assert trajectory.peak_speed == pytest.approx(experiments.dynamic_peak_speed_mps, abs=0.01)
    turn = trajectory.state(trajectory.end_time()).pose[2] - trajectory.state(0.0).pose[2]
    assert np.degrees(abs(turn)) >= 90.0
    assert scenario.control_rate_hz == experiments.qp_rate_hz


@pytest.mark.parametrize("text, message", [
    ("strategy: {servo: fast}", "key 'strategy.servo': expected one of ['avs', 'apvs', 'ipvs']"),
    ("camera: {rate_hz: fast}", "key 'camera.rate_hz': expected a number, got 'fast'"),
    ("camera: {width: 64.5}", "key 'camera.width': expected an integer"),
    ("robot: {arm_q: [1, 2]}", "key 'robot.arm_q': expected 6 joint angles"),
    ("robot: {odometry: {scale_error: [0.1]}}",
     "key 'robot.odometry.scale_error': expected [x, y], got [0.1]"),
    ("robot: {odometry: {yaw_noise_density: -1}}",
     "key 'robot.odometry.yaw_noise_density': must be >= 0, got -1.0"),
    ("robot: {odometry: {yaw_rate: 1}}", "unknown key 'robot.odometry.yaw_rate'"),
    ("target: {waypoints: [[1, 2, 3]]}", "key 'target.waypoints[0]': expected [x, y]"),
    ("target: {speed: 3}", "unknown key 'target.speed'"),
    ("target: {board: [-0.455, 0.5]}", "key 'target.board': the board at [-0.455, 0.5] overlaps"),
    ("target: {board: [-0.6, 0.2]}", "key 'target.board': the board (0.6 m high) reaches below"),
    ("target: {board: [0.4]}", "key 'target.board': expected [x, z]"),
    ("durations: 3", "unknown key 'durations'"),
    ("duration_s: -1", "key 'duration_s': must be > 0"),
    ("seed: -3", "key 'seed': must be >= 0"),
    ("plant_time_step_s: 0.05", "key 'plant_time_step_s': must be in (0, 0.01]"),
    ("robot: [1, 2]", "key 'robot': expected a mapping"),
    ("{{{", "not valid YAML"),
])
def test_bad_scenario_files_name_the_file_and_the_key(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as error:
        load_scenario(path)
    assert str(path) in str(error.value)
    assert message in str(error.value)


def test_the_plant_steps_once_per_control_period_unless_set(tmp_path):
    scenario = load_scenario("dynamic_target")
    assert scenario.plant_step_s == 1.0 / paper_params().experiments.qp_rate_hz
    path = tmp_path / "rates.yaml"
    path.write_text("control_rate_hz: 250.0\n")
    assert load_scenario(path).plant_step_s == 1.0 / 250.0
    path.write_text("plant_time_step_s: 0.001\n")
    assert load_scenario(path).plant_step_s == 0.001


def test_overrides_set_nested_keys_and_keep_the_rest():
    shipped = load_scenario("dynamic_target")
    scenario = load_scenario("dynamic_target", ["detector.method=markers",
                                                "robot.arm_q=[0, -1.5, 1.4, 0, 1.3, 0.5]",
                                                "duration_s=12"])
    assert scenario.detector.method == "markers"
    assert scenario.robot.arm_q == [0.0, -1.5, 1.4, 0.0, 1.3, 0.5]
    assert scenario.duration_s == 12.0
    assert scenario.detector.roi_margin_px == shipped.detector.roi_margin_px  # vision.yaml's
    assert scenario.target.waypoints == shipped.target.waypoints


@pytest.mark.parametrize("override, message", [
    ("detector.methd=markers", "unknown key 'detector.methd'"),
    ("detector.method=foo", "key 'detector.method': expected one of ['board', 'markers']"),
    ("duration_s=-1", "key 'duration_s': must be > 0"),
    ("seed", "override 'seed': expected key=value"),
    ("name.x=1", "key 'name' is not a mapping"),
    ("robot.arm_q=[1, 2", "value is not YAML"),
])
def test_a_bad_override_is_named(override, message):
    with pytest.raises(ConfigError) as error:
        load_scenario("dynamic_target", [override])
    assert f"with --set {override}" in str(error.value)
    assert message in str(error.value)


def test_missing_scenario_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"no_such\.yaml: no such file"):
        load_scenario(tmp_path / "no_such.yaml")


def test_strategy_names():
    assert parse_strategy("APVS+DT2C").name == "apvs+dt2c"
    with pytest.raises(ValueError, match="unknown strategy 'pbvs\\+dt2c'"):
        parse_strategy("pbvs+dt2c")


def test_seed_perturbs_the_initial_pose_reproducibly():
    scenario = load_scenario("dynamic_target")
    base = np.asarray(scenario.robot.base_pose)
    np.testing.assert_allclose(scenario.perturbed_base_pose(), base)
    scenario.seed = 3
    first = scenario.perturbed_base_pose()
    assert 0 < np.linalg.norm(first - base) < 0.5
    np.testing.assert_allclose(scenario.perturbed_base_pose(), first)


def test_a_leg_without_waypoints_is_named():
    with pytest.raises(ConfigError, match=r"target\.then\[0\]\.waypoints"):
        load_scenario("target_reverses", ["target.then=[{hold_s: 1.0}]"])
