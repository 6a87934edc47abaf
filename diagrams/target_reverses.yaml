# Beyond the paper (issue #17): the target drives away, stops hard and reverses toward the
# robot. The robot and its arm start as in the dynamic scenario; the vehicle stands with its
# board toward the robot, holds for 8 s while the robot closes in, drives 3 m away in 3 s
# (cubic law: peak 1.5 m/s, braking at up to 2 m/s^2 at the end), stops for 1 s, and backs
# 3.5 m toward the robot in 6 s (peak 0.875 m/s, within the base's 1 m/s), past where it
# started. Robot-target contact is simulated. Schema: dt2c_drake/sim/scenario.py.
name: target_reverses
seed: 0
duration_s: 30.0
robot_target_contact: true
strategy: {servo: apvs, controller: dt2c}
robot:
  base_pose: [0.0, 0.0, 0.0]
  arm_q: [-0.33161, -1.43117, 0.95993, 0.5236, 1.23918, -0.01745]
  initial_perturbation: [0.05, 0.05, 0.02]
target:
  initial_pose: [3.5, 0.0, 0.0]
  waypoints: [[6.5, 0.0]]
  hold_s: 8.0
  duration_s: 3.0
  then:
    - {waypoints: [[3.0, 0.0]], hold_s: 1.0, duration_s: 6.0, reverse: true}
camera_mode: rendered
camera: {width: 848, height: 480, fov_x_deg: 90.0, rate_hz: 30.0}
