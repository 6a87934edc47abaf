# Beyond the paper (issue #17): a third held-out check of the collision guard, declared
# before its first run (with the guard's sixth design, docs/collision.md). The vehicle stands
# to the left of the robot's line, turned toward it, holds for 7 s, drives away along a
# curve to the right (3 s, peak 1.46 m/s), stops for 0.8 s, and backs along a curve toward
# the robot's right (6 s, peak 0.93 m/s, near the base's 1 m/s), its heading turning by up
# to 0.44 rad. Robot-target contact is simulated. Schema: dt2c_drake/sim/scenario.py.
name: target_reverses_offset
seed: 0
duration_s: 28.0
robot_target_contact: true
strategy: {servo: apvs, controller: dt2c}
robot:
  base_pose: [0.0, 0.0, 0.0]
  arm_q: [-0.33161, -1.43117, 0.95993, 0.5236, 1.23918, -0.01745]
  initial_perturbation: [0.05, 0.05, 0.02]
target:
  initial_pose: [3.4, 0.7, -0.2]
  waypoints: [[6.3, 0.3]]
  hold_s: 7.0
  duration_s: 3.0
  then:
    - {waypoints: [[4.4, -0.1], [2.7, -0.6]], hold_s: 0.8, duration_s: 6.0, reverse: true}
camera_mode: rendered
camera: {width: 848, height: 480, fov_x_deg: 90.0, rate_hz: 30.0}
