# Beyond the paper (issue #17): a second held-out check of the collision guard, declared
# before its first run (with the guard's fifth design, docs/collision.md). The vehicle holds
# for 6 s, drives away curving to the right (3 s, peak 1.28 m/s), stops for only 0.5 s, and
# backs along a curve that crosses the robot's line of approach from right to left (6.5 s,
# peak 0.89 m/s, within the base's 1 m/s), its heading turning by up to 0.48 rad.
# Robot-target contact is simulated. Schema: dt2c_drake/sim/scenario.py.
name: target_reverses_late
seed: 0
duration_s: 28.0
robot_target_contact: true
strategy: {servo: apvs, controller: dt2c}
robot:
  base_pose: [0.0, 0.0, 0.0]
  arm_q: [-0.33161, -1.43117, 0.95993, 0.5236, 1.23918, -0.01745]
  initial_perturbation: [0.05, 0.05, 0.02]
target:
  initial_pose: [3.5, 0.0, 0.0]
  waypoints: [[5.9, -0.8]]
  hold_s: 6.0
  duration_s: 3.0
  then:
    - {waypoints: [[4.3, -0.4], [2.4, 0.7]], hold_s: 0.5, duration_s: 6.5, reverse: true}
camera_mode: rendered
camera: {width: 848, height: 480, fov_x_deg: 90.0, rate_hz: 30.0}
