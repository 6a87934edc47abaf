# Beyond the paper (issue #17): a held-out check of the collision guard, declared before its
# first run. As target_reverses, but the vehicle curves: after its 8 s hold it drives away
# to the left (3.5 s, peak 1.27 m/s), stops for 1 s, and backs along a curve that crosses
# the robot's line of approach from left to right (7 s, peak 0.83 m/s, within the base's
# 1 m/s), its heading turning by up to 0.25 rad on the way. Robot-target contact is
# simulated. Schema: dt2c_drake/sim/scenario.py.
name: target_reverses_curved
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
  waypoints: [[6.3, 0.9]]
  hold_s: 8.0
  duration_s: 3.5
  then:
    - {waypoints: [[4.6, 0.2], [2.9, -0.9]], hold_s: 1.0, duration_s: 7.0, reverse: true}
camera_mode: rendered
camera: {width: 848, height: 480, fov_x_deg: 90.0, rate_hz: 30.0}
