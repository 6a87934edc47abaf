# Beyond the paper (issue #17): a fourth held-out check of the collision guard, declared
# before its first run (after the guard's sixth design, docs/collision.md). The vehicle
# stands right of the robot's line, turned toward its left, holds for 7 s, drives away to
# the left (3 s), stops for 0.6 s, backs toward the robot (3.5 s), stops for 0.5 s, drives
# away again (2.5 s), stops for 0.5 s and backs past where it started, to the robot's
# right (5.5 s). Its backing legs peak at 0.82-0.88 m/s, within the base's 1 m/s; its
# heading stays within 0.12-0.42 rad.
# Robot-target contact is simulated. Schema: dt2c_drake/sim/scenario.py.
name: target_reverses_twice
seed: 0
duration_s: 30.0
robot_target_contact: true
strategy: {servo: apvs, controller: dt2c}
robot:
  base_pose: [0.0, 0.0, 0.0]
  arm_q: [-0.33161, -1.43117, 0.95993, 0.5236, 1.23918, -0.01745]
  initial_perturbation: [0.05, 0.05, 0.02]
target:
  initial_pose: [3.3, -0.5, 0.25]
  waypoints: [[6.0, 0.4]]
  hold_s: 7.0
  duration_s: 3.0
  then:
    - {waypoints: [[4.0, 0.0]], hold_s: 0.6, duration_s: 3.5, reverse: true}
    - {waypoints: [[5.5, 0.5]], hold_s: 0.5, duration_s: 2.5}
    - {waypoints: [[2.6, -0.3]], hold_s: 0.5, duration_s: 5.5, reverse: true}
camera_mode: rendered
camera: {width: 848, height: 480, fov_x_deg: 90.0, rate_hz: 30.0}
